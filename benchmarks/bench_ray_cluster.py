"""What a one-machine Ray cluster costs (the one ``.ci/ray.sh`` starts for CI) and a tiny sweep on it against the same
sweep on a local process pool.

Starts the cluster with ``.ci/ray.sh start`` (2 CPUs, token authentication), measures its start time and the
resident memory of its processes while idle, runs ``compare`` on 3 tiny runs + their references with
``--ray-address`` and with ``--workers 2``, and stops the cluster (``.ci/ray.sh stop``, which runs ``ray stop``:
every Ray process of this user ends, so the script refuses to run while another Ray cluster is up).

Usage::

    python benchmarks/bench_ray_cluster.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SWEEP = ["compare", "--algos", "vdn", "--seeds", "3", "--timesteps", "600", "--eval-episodes", "2", "--no-optimizer",
         "--no-progress", "--n-aebs", "3", "--n-ues", "20", "--max-steps", "10", "--params", "learning_starts=100",
         "batch_size=32", "train_freq=1"]
RAY_TITLES = (b"ray::", b"raylet", b"gcs_server", b"ray/_private", b"ray/dashboard", b"ray.util.client")


def _ray_processes() -> dict[int, int]:
    """pid -> resident set size (KiB) of every Ray process on this machine."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes()
            status = (entry / "status").read_text()
        except OSError:
            continue
        if any(t in cmd for t in RAY_TITLES):
            rss = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), 0)
            out[int(entry.name)] = rss
    return out


def _sweep(extra: list[str], env: dict[str, str]) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "experiments.cli", *SWEEP, *extra, "--out", out], check=True,
                       capture_output=True, env={**env, "SB3_HCMIX_TORCH_THREADS": "1"})
        return time.perf_counter() - t0


def main() -> int:
    if _ray_processes():
        print("another Ray cluster runs on this machine; stop it first (this benchmark ends with `ray stop`)",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    subprocess.run(["bash", str(REPO / ".ci" / "ray.sh"), "start"], check=True, capture_output=True)
    start_s = time.perf_counter() - t0
    try:
        time.sleep(5.0)  # let the agents finish starting
        procs = _ray_processes()
        address = (REPO / ".ci" / "ray_address").read_text().strip()
        env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(REPO / ".ci" / "ray_auth_token")}
        ray_s = _sweep(["--ray-address", address], env)
        pool_s = _sweep(["--workers", "2"], dict(os.environ))
    finally:
        subprocess.run(["bash", str(REPO / ".ci" / "ray.sh"), "stop"], check=False, capture_output=True)
    load = os.getloadavg()[0]
    print(f"| measure | value |\n|---|---|\n| `.ci/ray.sh start` wall time | {start_s:.1f} s |\n"
          f"| Ray processes while idle | {len(procs)} |\n| their resident memory | {sum(procs.values()) / 1024:.0f} MiB |\n"
          f"| compare, 3 tiny runs + references, `--ray-address` (2 CPUs) | {ray_s:.1f} s |\n"
          f"| the same, `--workers 2` | {pool_s:.1f} s |\n| load average (1 min) at the end | {load:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
