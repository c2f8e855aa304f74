# CPU image of gppo-study, built from the same pins as CI (constraints.txt).
#   docker build -t gppo-study .
#   docker run --rm -v "$PWD/runs:/home/gppo/work/runs" gppo-study run /opt/gppo-study/studies/quickstart.yaml
#
# BASE: any image with Python 3.11 as `python3.11`, its venv module and `useradd`; Docker Hub's
# python:3.11-slim by default. `nox -s image` builds this file on a Debian bookworm base that it
# makes locally, with buildah and no image registry.
ARG BASE=python:3.11-slim
FROM ${BASE}

# torch's CPU build comes from PyTorch's own index (a torch from PyPI is a multi-GB CUDA build).
# Where that index is out of reach, build with --build-arg TORCH_INDEX= (empty) and a folder that
# holds the CPU wheel mounted into the build, named by WHEELS (buildah/podman:
# -v DIR:/wheels:ro --build-arg WHEELS=/wheels); `nox -s image` does that. Either way the build
# fails unless the torch it installed is a CPU build.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG WHEELS=

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

# A venv rather than the system Python: Debian's refuses pip installs (PEP 668), Docker Hub's
# takes them; the venv behaves the same on both.
RUN useradd --create-home --uid 1000 gppo \
    && install -d -o gppo -g gppo /home/gppo/work \
    && python3.11 -m venv /opt/venv

WORKDIR /opt/gppo-study
# Dependencies first, from the metadata alone: with no package copied yet this installs only what
# pyproject.toml requires, and an empty README.md (the package's long description) stands in for
# the real one, so that editing the code or the README reuses this layer.
COPY constraints.txt pyproject.toml ./
RUN touch README.md \
    && pip install ${TORCH_INDEX:+--extra-index-url "$TORCH_INDEX"} ${WHEELS:+--find-links "$WHEELS"} \
        -c constraints.txt . \
    && python -c "import torch, sys; sys.exit(torch.version.cuda and f'torch {torch.__version__} is a CUDA build')"
COPY README.md ./
COPY gppo ./gppo
COPY studies ./studies
RUN pip install --no-deps --force-reinstall -c constraints.txt . \
    && gppo-study --help > /dev/null

USER 1000:1000
WORKDIR /home/gppo/work
ENTRYPOINT ["gppo-study"]
CMD ["--help"]
