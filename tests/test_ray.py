"""A sweep on a real Ray cluster (``.ci/ray.sh start``): a worker killed mid-run, each run finished once, the table
of a local run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments.ray_runner import TASK_NAME_PREFIX
from experiments.rundir import DONE_FILE, is_done, read_json

#: A sweep of 3 tiny runs + 1 reference job; 600 steps with a gradient step per step take a few seconds per run,
#: long enough to kill a worker in the middle of one.
SWEEP = ["compare", "--algos", "vdn", "--seeds", "3", "--timesteps", "600", "--eval-episodes", "2", "--no-optimizer",
         "--no-progress", "--n-aebs", "3", "--n-ues", "20", "--max-steps", "10"]
#: Timing columns differ between any two executions; everything else in the table must be identical.
TIMING_PREFIXES = ("train_wall_s", "train_cpu_s")


def _running_tasks(kind: str = "runs/") -> dict[int, str]:
    """pid -> process title of every Ray worker process running one of our tasks (``ray::sb3-hcmix <kind>...``)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                title = (entry / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
            except OSError:
                continue
            if title.startswith(f"ray::{TASK_NAME_PREFIX} {kind}"):
                out[int(entry.name)] = title
    return out


def _table(path: Path) -> tuple[list[dict], list[dict]]:
    doc = read_json(path / "compare.json")
    rows = [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIXES)} for r in doc["rows"]]
    return rows, doc["references"]


def test_sweep_on_ray_survives_a_killed_worker_and_gives_the_local_table(tmp_path: Path, ray_cluster, fast_hp_file):
    address, env = ray_cluster
    out = tmp_path / "ray"
    cmd = [sys.executable, "-m", "experiments.cli", *SWEEP, "--hyperparams", fast_hp_file, "--ray-address", address,
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**env, "SB3_HCMIX_TORCH_THREADS": "1"})
    victim = None
    try:
        deadline = time.time() + 120
        while victim is None:
            assert proc.poll() is None, proc.communicate()
            assert time.time() < deadline, "no task started on the cluster in time"
            tasks = _running_tasks()
            if tasks:
                time.sleep(1.0)  # well into its training (one run takes a few seconds)
                pid, title = next(iter(tasks.items()))
                if _running_tasks().get(pid) == title:  # still on the same run: kill it in the middle
                    os.kill(pid, signal.SIGKILL)
                    victim = (pid, title.split(" ", 1)[1])
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr[-3000:]
    assert "FAILED" not in stderr, stderr[-3000:]

    # every run finished exactly once: one published directory per run, none from the killed worker
    info = read_json(out / "run_info.json")
    assert info["total"] == 4 and info["ran"] == 4 and info["failures"] == []
    runs = sorted(out.glob("runs/*/*/seed*"))
    assert len(runs) == 3 and all(is_done(r) for r in runs)
    killed_pid, killed_key = victim
    finished_by = {"/".join(r.parts[-4:]): read_json(r / DONE_FILE)["pid"] for r in runs}
    assert killed_key in finished_by and finished_by[killed_key] != killed_pid, "the killed run was run again"
    assert not [p for p in out.rglob(".*") if ".tmp-" in p.name], "temp directories left in the output"

    # the same sweep on this machine: the same table
    local = tmp_path / "local"
    res = subprocess.run([sys.executable, "-m", "experiments.cli", *SWEEP, "--hyperparams", fast_hp_file,
                          "--out", str(local)], capture_output=True, text=True, timeout=240,
                         env={**os.environ, "SB3_HCMIX_TORCH_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    assert _table(out) == _table(local)

    # resumable from the run directories: the same command again has nothing left to do
    before = read_json(out / "compare.json")["rows"]
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert read_json(out / "run_info.json")["ran"] == 0
    assert read_json(out / "compare.json")["rows"] == before  # timings included: the same runs


@pytest.fixture
def fast_hp_file(tmp_path: Path) -> str:
    """Learning from step 100 with small batches and a gradient step per env step (seconds per tiny run)."""
    path = tmp_path / "hp.json"
    path.write_text(json.dumps({"learning_starts": 100, "batch_size": 32, "train_freq": 1}))
    return str(path)


def test_tuning_workers_on_ray_share_one_postgresql_study(tmp_path: Path, ray_cluster, postgres_url) -> None:
    """``tune --ray-address``: the workers are Ray tasks (not the command's process) on one PostgreSQL study, which
    ends with exactly the target of finished trials."""
    import uuid

    import optuna

    from tuning.storage import resolve_storage

    address, env = ray_cluster
    name = f"test-ray-{uuid.uuid4().hex[:10]}"
    fast = {"learning_starts": 100, "batch_size": 64, "train_freq": 4, "gradient_steps": 1}
    cmd = [sys.executable, "-m", "experiments.cli", "tune", "--algo", "vdn", "--max-trials", "3", "--workers", "2", "--ray-address",
           address, "--storage", postgres_url, "--study", name, "--timesteps", "200", "--eval-freq", "100",
           "--n-aebs", "3", "--n-ues", "20", "--max-steps", "10", "--eval-episodes", "2", "--pruner", "none",
           *[a for k, v in fast.items() for a in ("--set", f"{k}={json.dumps(v)}")]]
    storage = resolve_storage(postgres_url, tmp_path / "unused.journal")
    try:
        proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env={**env, "SB3_HCMIX_TORCH_THREADS": "1"})
        seen: set[int] = set()  # Ray worker processes running a tuning worker task
        deadline = time.time() + 240
        while proc.poll() is None and time.time() < deadline:
            seen |= {pid for pid, title in _running_tasks("tune worker ").items()}
            time.sleep(0.1)
        _, stderr = proc.communicate(timeout=30)
        assert proc.returncode == 0, stderr[-3000:]
        study = optuna.load_study(study_name=name, storage=storage)
        trials = study.get_trials()
        # exactly the target finished; a trial two workers started at the same instant gives its slot up (FAIL,
        # "surplus", tuning/study.py) and is the only other state allowed
        assert [t.state.name for t in trials if t.state.name == "COMPLETE"] == ["COMPLETE"] * 3
        others = [t for t in trials if t.state.name != "COMPLETE"]
        assert all(t.state.name == "FAIL" and t.user_attrs.get("surplus") for t in others), others
        pids = {t.user_attrs["pid"] for t in trials}
        assert seen and pids <= seen, (pids, seen)  # every trial ran in a Ray task, none in the command itself
    finally:
        try:
            optuna.delete_study(study_name=name, storage=storage)
        except KeyError:
            pass
