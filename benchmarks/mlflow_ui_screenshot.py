"""A screenshot of a study's parent run in a real ``mlflow ui``, taken by headless Chromium.

By default it makes a tiny study first (GPPO and PPO, 3 seeds, 400 Pendulum-v1 steps, evaluated
on nominal and gravity x0.5: under a minute on 2 cores), runs it with ``gppo-study run`` and
reports it with ``gppo-study report --quick``, so the parent run carries the study's answer and
the report; ``--study FILE`` takes an existing study instead (its store must have been run).
Then it starts ``mlflow ui`` on the study's store on a free local port, waits for its health
endpoint, opens the parent run's page in Chromium (``--headless --screenshot``, with a virtual
time budget so that the React UI has rendered) and writes the PNG.

    python benchmarks/mlflow_ui_screenshot.py [--study FILE] [--out PNG] [--size W,H]

Chromium: Debian's ``chromium`` package (``apt-get install chromium``), or any Chromium or
Chrome binary given with ``--chromium``.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from mlflow.tracking import MlflowClient

from gppo.cli import main as gppo_study
from gppo.spec.study_spec import load_study

TINY = """\
name: screenshot
output: {out}
seeds: 3
algorithms:
  - {{name: gppo, overrides: {{rollout_steps: 64, minibatch_size: 64, epochs: 2, num_inducing: 8,
      num_sigma_points: 2}}}}
  - {{name: ppo, overrides: {{rollout_steps: 64, minibatch_size: 64, epochs: 2, hidden: [16, 16]}}}}
environments:
  - {{id: Pendulum-v1, steps: 400, num_envs: 2}}
perturbations: {{train: [nominal], evaluate: [nominal, gravity=0.5]}}
evaluation: {{episodes: 2}}
executor: {{kind: local, workers: 2}}
"""
#: Seconds ``mlflow ui`` may take to answer its health endpoint.
UI_START_S = 120


def free_port() -> int:
    """A TCP port nothing listens on now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def parent_run_page(uri: str, study: str) -> str:
    """The UI path of the study's parent run: ``#/experiments/<id>/runs/<id>``."""
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name(study)
    if experiment is None:
        raise SystemExit(f"{uri} has no experiment {study!r}: run the study first")
    found = client.search_runs([experiment.experiment_id], "tags.`gppo.role` = 'study'")
    if not found:
        raise SystemExit(f"study {study!r} has no parent run in {uri}")
    return f"#/experiments/{experiment.experiment_id}/runs/{found[0].info.run_id}"


def wait_for_ui(url: str, server: subprocess.Popen[bytes], log: Path) -> None:
    """Return once ``url``/health answers; fail naming what did not happen."""
    deadline = time.monotonic() + UI_START_S
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"mlflow ui exited ({server.returncode}):\n{log.read_text()}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as answer:
                if answer.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise SystemExit(f"mlflow ui did not answer {url}/health within {UI_START_S} s")


def screenshot(chromium: str, url: str, out: Path, size: str, budget_ms: int) -> None:
    """Render ``url`` in headless Chromium and write the PNG ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="gppo-chromium-") as profile:
        subprocess.run(
            [
                chromium,
                "--headless",
                "--no-sandbox",  # needed as root (containers); harmless otherwise
                "--disable-gpu",
                "--hide-scrollbars",
                f"--user-data-dir={profile}",
                f"--window-size={size}",
                f"--virtual-time-budget={budget_ms}",
                f"--screenshot={out}",
                url,
            ],
            check=True,
            capture_output=True,
            timeout=300,
        )
    if not out.is_file() or out.stat().st_size == 0:
        raise SystemExit(f"Chromium wrote no screenshot to {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--study", help="an existing study file (default: a tiny one, run now)")
    parser.add_argument("--out", default="reports/mlflow_ui/parent_run.png")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "chromium")
    parser.add_argument("--size", default="1400,2000", help="window WIDTH,HEIGHT in pixels")
    parser.add_argument("--budget-ms", type=int, default=20_000, help="virtual time to render")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="gppo-ui-") as tmp:
        if args.study is None:
            study = Path(tmp) / "study.yaml"
            study.write_text(TINY.format(out=Path(tmp) / "out"))
            if gppo_study(["run", str(study)]) != 0:
                raise SystemExit("the tiny study failed")
            if gppo_study(["report", str(study), "--quick"]) != 0:
                raise SystemExit("the tiny study's report failed")
        else:
            study = Path(args.study)
        spec = load_study(study)
        page = parent_run_page(spec.tracking_uri, spec.name)
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        log = Path(tmp) / "mlflow-ui.log"
        with log.open("wb") as sink:
            server = subprocess.Popen(
                [
                    sys.executable, "-m", "mlflow", "ui",
                    "--backend-store-uri", spec.tracking_uri,
                    "--host", "127.0.0.1", "--port", str(port),
                ],
                stdout=sink,
                stderr=subprocess.STDOUT,
            )  # fmt: skip
        try:
            wait_for_ui(url, server, log)
            screenshot(args.chromium, f"{url}/{page}", Path(args.out), args.size, args.budget_ms)
        finally:
            server.terminate()
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
    print(f"wrote {args.out}: {url}/{page} (mlflow ui --backend-store-uri {spec.tracking_uri})")


if __name__ == "__main__":
    main()
