# CPU image of gppo-study, built from the same pins as CI (constraints.txt).
#   docker build -t gppo-study .
#   docker run --rm -v "$PWD/runs:/home/gppo/work/runs" gppo-study run /opt/gppo-study/studies/quickstart.yaml
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1

RUN useradd --create-home --uid 1000 gppo

WORKDIR /opt/gppo-study
COPY constraints.txt pyproject.toml README.md ./
COPY gppo ./gppo
COPY studies ./studies
# The CPU wheel of torch lives on PyTorch's own index; the constraints pin its version.
RUN pip install --extra-index-url https://download.pytorch.org/whl/cpu -c constraints.txt .

USER 1000:1000
WORKDIR /home/gppo/work
ENTRYPOINT ["gppo-study"]
CMD ["--help"]
