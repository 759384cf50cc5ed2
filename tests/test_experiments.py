"""Run directories, resumption, the work queues (local and Optuna storage), killed workers, tables and plots."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from env import AeBSConfig
from experiments import plots, tables
from experiments.runs import (
    DONE_FILE,
    EvalSettings,
    ReferenceSettings,
    ReferenceSpec,
    TrainSpec,
    cleanup_stale_tmp,
    execute_job,
    is_done,
    load_result,
    read_json,
    setting_slug,
    write_json_atomic,
)
from experiments.sweeps import (
    FIGURES,
    OptunaQueue,
    Sweep,
    run_jobs,
)
from sb3_hcmix.algorithms import resolve_preset

TINY = AeBSConfig(n_aebs=3, n_ues=20, max_steps=10).to_dict()
EVAL = EvalSettings(n_episodes=2, curve_every=100, curve_episodes=1)


def tiny_spec(algo: str = "vdn", seed: int = 0, timesteps: int = 150, **hp: object) -> TrainSpec:
    hyper = {**resolve_preset(algo), "learning_starts": 100, "batch_size": 32, **hp}
    return TrainSpec(algo=algo, config=TINY, hyperparams=hyper, hyperparams_source="test", timesteps=timesteps,
                     seed=seed, eval=EVAL)


def tiny_reference() -> ReferenceSpec:
    return ReferenceSpec(config=TINY, eval=EVAL,
                         references=ReferenceSettings(n_random_layouts=10, optimizer_budget=None))


# ============================================================================================== files
def test_write_json_atomic_replaces_and_leaves_no_temp(tmp_path: Path) -> None:
    path = tmp_path / "a" / "x.json"
    write_json_atomic(path, {"v": 1, "nan": float("nan"), "arr": np.arange(3)})
    write_json_atomic(path, {"v": 2})
    assert read_json(path) == {"v": 2}
    assert [p.name for p in path.parent.iterdir()] == ["x.json"]
    write_json_atomic(path, {"nan": float("nan"), "arr": np.arange(3)})
    assert read_json(path) == {"nan": None, "arr": [0, 1, 2]}  # strict JSON: NaN stored as null


def test_keys_depend_on_content_and_shared_settings_share_directories() -> None:
    a, b = tiny_spec(), tiny_spec()
    assert a.key == b.key
    assert tiny_spec(timesteps=151).key != a.key
    assert tiny_spec(learning_rate=1e-4).key != a.key
    assert tiny_spec(seed=1).key.rsplit("/", 1)[0] == a.key.rsplit("/", 1)[0]
    assert setting_slug(AeBSConfig().to_dict()).startswith("default-")
    assert setting_slug(TINY).startswith("max_steps=10,n_aebs=3,n_ues=20-")


def test_cleanup_removes_only_dead_local_temp_dirs(tmp_path: Path) -> None:
    from experiments.runs import _hostname

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".seed0.tmp-{_hostname()}-{dead.pid}"
    alive = tmp_path / f".seed1.tmp-{_hostname()}-{os.getpid()}"
    remote = tmp_path / f".seed2.tmp-otherhost-{dead.pid}"
    for d in (stale, alive, remote):
        d.mkdir()
    assert cleanup_stale_tmp(tmp_path) == 1
    assert not stale.exists() and alive.exists() and remote.exists()


# ============================================================================================== resume
def test_resume_skips_finished_and_redoes_incomplete(tmp_path: Path) -> None:
    jobs = [tiny_reference(), tiny_spec(seed=0), tiny_spec(seed=1)]
    first = run_jobs(jobs, tmp_path, progress=False, log=lambda m: None)
    assert first.ran == 3 and not first.failures
    runs = [tmp_path / j.key for j in jobs[1:]]
    assert all(is_done(r) for r in runs)
    stamps = [(r / DONE_FILE).stat().st_mtime_ns for r in runs]

    again = run_jobs(jobs, tmp_path, progress=False, log=lambda m: None)
    assert again.ran == 0 and again.skipped == 3
    assert [(r / DONE_FILE).stat().st_mtime_ns for r in runs] == stamps

    # an incomplete directory (no done.json, e.g. copied half-way by hand) is redone; the finished one is untouched
    (runs[1] / DONE_FILE).unlink()
    (runs[1] / "metrics.json").write_text("{trunc")
    third = run_jobs(jobs, tmp_path, progress=False, log=lambda m: None)
    assert third.ran == 1 and third.skipped == 2
    assert (runs[0] / DONE_FILE).stat().st_mtime_ns == stamps[0]
    assert is_done(runs[1]) and load_result(runs[1])["seed"] == 1
    assert not [p for p in runs[1].parent.iterdir() if p.name.startswith(".")]  # no temp or stale leftovers


def test_failed_run_is_reported_and_leaves_no_directory(tmp_path: Path) -> None:
    bad = tiny_spec(learning_rate="not-a-number")
    good = tiny_spec(seed=3)
    report = run_jobs([bad, good], tmp_path, progress=False, log=lambda m: None)
    assert report.ran == 1 and [k for k, _ in report.failures] == [bad.key]
    assert not (tmp_path / bad.key).exists() and is_done(tmp_path / good.key)
    assert not [p for p in (tmp_path / bad.key).parent.iterdir()]


# ============================================================================================== killed worker
_SWEEP_SCRIPT = """
import json, sys
from experiments.runs import job_from_dict
from experiments.sweeps import run_jobs
jobs = [job_from_dict(d) for d in json.load(open(sys.argv[1]))]
storage = sys.argv[3] if len(sys.argv) > 3 else None
run_jobs(jobs, sys.argv[2], workers=1, storage=storage, study_name="killed", progress=False, log=print)
"""


def _run_and_kill_after_first(tmp_path: Path, jobs: list[TrainSpec], storage: str | None) -> None:
    spec_file = tmp_path / "jobs.json"
    spec_file.write_text(json.dumps([j.to_dict() for j in jobs]))
    script = tmp_path / "sweep.py"
    script.write_text(_SWEEP_SCRIPT)
    cmd = [sys.executable, str(script), str(spec_file), str(tmp_path / "out")] + ([storage] if storage else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = tmp_path / "out" / jobs[0].key / DONE_FILE
    deadline = time.time() + 240
    try:
        while not first.exists():
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.time() < deadline, "the first run did not finish in time"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)  # the hardest kill: no cleanup code runs
        proc.wait()  # reap it, so that its pid is really gone
    assert not is_done(tmp_path / "out" / jobs[1].key), "the second run finished before the kill"


@pytest.mark.parametrize("use_storage", [False, True], ids=["local", "optuna-journal"])
def test_killed_worker_loses_no_finished_result(tmp_path: Path, use_storage: bool) -> None:
    jobs = [tiny_spec(seed=0, timesteps=120), tiny_spec(seed=1, timesteps=600)]
    storage = str(tmp_path / "queue.journal") if use_storage else None
    _run_and_kill_after_first(tmp_path, jobs, storage)
    out = tmp_path / "out"
    first = out / jobs[0].key
    assert is_done(first)
    metrics = load_result(first)
    assert metrics["seed"] == 0 and len(metrics["evaluation"]["deployment_ee_mbit_per_j"]) == 2
    from sb3_hcmix.algorithms import load_model

    load_model("vdn", str(first / "model.zip"), device="cpu")  # the model file is intact
    stamp = (first / DONE_FILE).stat().st_mtime_ns

    report = run_jobs(jobs, out, storage=storage, study_name="killed", progress=False, log=lambda m: None)
    assert report.ran == 1, report
    assert (first / DONE_FILE).stat().st_mtime_ns == stamp
    assert is_done(out / jobs[1].key)
    assert not [p for p in (out / jobs[1].key).parent.iterdir() if p.name.startswith(".")]
    if use_storage:
        queue = OptunaQueue(storage, "killed", tmp_path / "unused.journal")
        states = {t.number: t.state.name for t in queue.trials()}
        # one COMPLETE trial per run (where the kill landed decides whether a FAIL trial of it exists too)
        assert list(states.values()).count("COMPLETE") == 2
        assert set(states.values()) <= {"COMPLETE", "FAIL"}
        assert set(queue.completed_results()) == {j.key for j in jobs}


# ============================================================================================== Optuna work queue
def test_optuna_queue_two_workers_run_each_job_exactly_once(tmp_path: Path) -> None:
    jobs = [tiny_reference()] + [tiny_spec(algo=a, seed=s, timesteps=40) for a in ("vdn", "ddpg") for s in (0, 1)]
    storage = str(tmp_path / "queue.journal")
    report = run_jobs(jobs, tmp_path / "out", workers=2, storage=storage, study_name="two", progress=False,
                      poll_s=0.5, log=lambda m: None)
    assert not report.failures and report.ran == len(jobs)
    queue = OptunaQueue(storage, "two", tmp_path / "unused.journal")
    trials = queue.trials()
    keys = [t.user_attrs["run_key"] for t in trials]
    # one trial per job: a worker that finds the queue empty must not add a second one for a run another worker has
    # finished but not yet reported (that race once added a COMPLETE trial without a worker)
    assert sorted(keys) == sorted(j.key for j in jobs)
    assert all(t.state.name == "COMPLETE" for t in trials)
    pids = {t.user_attrs["worker_pid"] for t in trials}
    assert os.getpid() not in pids  # run by the worker processes
    for job in jobs[1:]:
        assert is_done(tmp_path / "out" / job.key)
        assert read_json(tmp_path / "out" / job.key / DONE_FILE)["pid"] in pids
    # the storage holds the metrics, so a machine without the run directories can build the table
    results = queue.completed_results()
    assert results[jobs[1].key]["evaluation"]["deployment_ee_mbit_per_j"]
    # rerun: nothing left to do
    again = run_jobs(jobs, tmp_path / "out", storage=storage, study_name="two", progress=False, log=lambda m: None)
    assert again.ran == 0 and again.skipped == len(jobs)


@pytest.mark.parametrize("kind", ["journal", "sqlite", "postgresql"])
def test_optuna_queue_duplicates_and_stale_trials(tmp_path: Path, kind: str, request: pytest.FixtureRequest) -> None:
    """Claiming, duplicate detection and dead-worker recovery on each kind of storage."""
    import uuid

    if kind == "postgresql":
        storage = request.getfixturevalue("postgres_url")
        queue = OptunaQueue(storage, f"dup-{uuid.uuid4().hex[:10]}", tmp_path / "unused.journal", stale_after_s=3600)
    else:
        storage = str(tmp_path / ("q.journal" if kind == "journal" else "q.db"))
        queue = OptunaQueue(storage, "dup", tmp_path / "unused.journal", stale_after_s=3600)
    job = tiny_spec()
    # two machines enqueued the same run at the same moment: the second claim is dropped as a duplicate
    queue.study.enqueue_trial({}, user_attrs={"run_key": job.key})
    queue.study.enqueue_trial({}, user_attrs={"run_key": job.key})
    claimed = queue.claim()
    assert claimed is not None and claimed[2] == job.key
    assert queue.claim() is None
    assert sorted(t.state.name for t in queue.trials()) == ["PRUNED", "RUNNING"]
    # a worker (same host) that claims a run and dies: its RUNNING trial is marked FAIL, the run is re-enqueued
    other = tiny_spec(seed=7)
    queue.study.enqueue_trial({}, user_attrs={"run_key": other.key})
    claim_and_die = (
        "import os, sys\n"
        "from experiments.sweeps import OptunaQueue\n"
        "q = OptunaQueue(sys.argv[1], sys.argv[2], sys.argv[3])\n"
        "assert q.claim() is not None\n"
        "os._exit(0)  # no cleanup: as if killed right after the claim\n"
    )
    subprocess.run([sys.executable, "-c", claim_and_die, storage, queue.study_name, str(tmp_path / "u.journal")],
                   check=True, timeout=120)
    assert queue.enqueue_missing([other], tmp_path) == 0  # still RUNNING: not re-enqueued before recovery
    assert queue.recover_stale() == 1  # only the dead worker's trial; ours (alive) stays RUNNING
    assert queue.enqueue_missing([other], tmp_path) == 1
    assert queue.claim()[2] == other.key
    if kind == "postgresql":
        import optuna

        optuna.delete_study(study_name=queue.study_name, storage=queue.storage)


def test_enqueue_missing_leaves_a_finished_run_to_its_live_worker(tmp_path: Path) -> None:
    """A run whose done.json exists while its trial is still RUNNING (the worker is about to report) is neither
    re-enqueued nor recorded a second time; once that worker is gone, the finished run is recorded."""
    queue = OptunaQueue(str(tmp_path / "q.journal"), "race", tmp_path / "unused.journal", stale_after_s=3600)
    job = tiny_reference()
    assert queue.enqueue_missing([job], tmp_path) == 1
    trial_id, number, key = queue.claim()
    result = execute_job(job, tmp_path, progress=False)
    assert is_done(tmp_path / key)
    assert queue.enqueue_missing([job], tmp_path) == 0
    assert [t.state.name for t in queue.trials()] == ["RUNNING"]
    queue.complete(trial_id, number, result, 1.0)
    assert [t.state.name for t in queue.trials()] == ["COMPLETE"]
    # the same situation, but the worker died before reporting: recover_stale frees the trial, the run is recorded
    other = OptunaQueue(str(tmp_path / "q2.journal"), "race", tmp_path / "unused.journal", stale_after_s=0.0)
    assert other.enqueue_missing([job], tmp_path) == 0  # already done here: recorded at once, nothing to run
    assert [t.state.name for t in other.trials()] == ["COMPLETE"]
    assert other.trials()[0].user_attrs["result"]["key"] == job.key


_TWO_MACHINES = ["compare", "--algos", "vdn,ddpg", "--seeds", "2", "--timesteps", "40", "--eval-episodes", "2",
                 "--no-optimizer", "--no-progress", "--n-aebs", "3", "--n-ues", "20", "--max-steps", "10"]


def test_two_commands_share_one_sweep_without_shared_filesystem(tmp_path: Path) -> None:
    """Two ``compare`` commands (two "machines", separate output directories) on one storage: every run executes
    once in total, and both print the full table, built from the metrics the storage carries."""
    storage = str(tmp_path / "shared.journal")
    cmds = [[sys.executable, "-m", "experiments.cli", *_TWO_MACHINES, "--storage", storage, "--out",
             str(tmp_path / f"machine{i}")] for i in (0, 1)]
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
        assert "VDN-DDPG" in out and "DDPG (joint)" in out
    runs = [d for i in (0, 1) for d in (tmp_path / f"machine{i}").glob("runs/*/*/seed*") if is_done(d)]
    keys = ["/".join(d.parts[-4:]) for d in runs]
    assert len(keys) == 4 and len(set(keys)) == 4  # 2 algorithms x 2 seeds, each run exactly once in total
    for i in (0, 1):
        doc = read_json(tmp_path / f"machine{i}" / "compare.json")
        assert sorted((r["algo"], r["n_seeds"]) for r in doc["rows"]) == [("ddpg", 2), ("vdn", 2)]
        assert {r["reference"] for r in doc["references"]} == {"random", "kmeans", "optimized", "heuristic_kmeans",
                                                               "heuristic_optimized"}


def test_completed_results_feed_collect_results(tmp_path: Path) -> None:
    """A machine without the run directories builds its table from the storage's copy of the metrics."""
    from experiments.sweeps import collect_results

    job = tiny_spec()
    metrics = {"key": job.key, "seed": 0, "evaluation": {"deployment_ee_mbit_per_j": [1.0]}}
    assert collect_results([job], tmp_path, {job.key: metrics}) == {job.key: metrics}
    assert collect_results([job], tmp_path, None) == {}


# ============================================================================================== sweeps
def test_reproduce_sweeps_share_settings_and_follow_the_paper() -> None:
    from experiments.compare import ExperimentOptions
    from experiments.reproduce import build_reproduce_sweep, parse_figures

    assert parse_figures(["all"]) == ["fig3", "fig4", "fig5", "fig6", "fig7"]
    assert FIGURES["fig4"].x_values == (8, 10, 12, 14)
    assert FIGURES["fig3"].panels == ("ee", "capacity", "energy")
    paper_only = ExperimentOptions(budget="quick", seeds=1, obs_modes=["paper"])
    sweep, info = build_reproduce_sweep(["fig3", "fig4"], paper_only)
    # 5 UE counts + 4 AeBS counts, the default (100 UEs, 10 AeBSs) shared
    assert len(sweep.references) == 8
    assert len({j.key for j in sweep.jobs if isinstance(j, TrainSpec)}) == 8 * 4
    # the shared default setting is one run per (algo, seed), not one per figure (else its CI would be over copies)
    assert len(sweep.train) == 8 * 4
    assert {spec.config["obs_mode"] for spec in sweep.train} == {"paper"}
    sweep5, _ = build_reproduce_sweep(["fig5"], ExperimentOptions(budget="paper", algos=["hcmix"], obs_modes=["paper"]))
    assert len(sweep5.references) == 12 and len(sweep5.train) == 12 * 5  # the paper budget: 5 seeds
    # by default every figure runs in the paper's observation mode and, beside it, in the local one
    both, info = build_reproduce_sweep(["fig4"], ExperimentOptions(budget="quick", seeds=1))
    assert info["obs_modes"] == ["paper", "local"]
    assert sorted(spec.config["obs_mode"] for spec in both.train) == ["local"] * 16 + ["paper"] * 16
    # an obs_mode set on the command line runs that mode only; an unknown mode is refused
    only_local, _ = build_reproduce_sweep(["fig4"], ExperimentOptions(budget="quick", seeds=1,
                                                                     config={"obs_mode": "local"}))
    assert {spec.config["obs_mode"] for spec in only_local.train} == {"local"}
    with pytest.raises(ValueError, match="obs_modes"):
        build_reproduce_sweep(["fig4"], ExperimentOptions(budget="quick", obs_modes=["global"]))


def test_resolve_preset_sources(tmp_path: Path) -> None:
    assert resolve_preset("hcmix", "paper")["learning_rate"] == 0.01
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"learning_rate": 3e-4}))
    assert resolve_preset("vdn", str(flat))["learning_rate"] == 3e-4
    assert resolve_preset("vdn", str(flat))["batch_size"] == resolve_preset("vdn")["batch_size"]
    per_algo = tmp_path / "per.json"
    per_algo.write_text(json.dumps({"vdn": {"tau": 0.01}}))
    assert resolve_preset("vdn", str(per_algo))["tau"] == 0.01
    assert resolve_preset("qmix", str(per_algo)) == resolve_preset("qmix")
    exported = tmp_path / "best.json"
    exported.write_text(json.dumps({"algo": "sac", "hyperparams": {"learning_rate": 1e-3}}))
    with pytest.raises(ValueError, match="preset for 'sac'"):
        resolve_preset("vdn", str(exported))
    with pytest.raises(FileNotFoundError):
        resolve_preset("vdn", str(tmp_path / "missing.json"))
    # a bare file spelled as earlier versions did is read into constructor keywords, over the default preset
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps({"noise_std": 0.3, "net_arch": [128, 128]}))
    hp = resolve_preset("vdn", str(legacy))
    assert hp["action_noise_sigma"] == 0.3 and hp["policy_kwargs"] == {"net_arch": [128, 128]}
    assert "noise_std" not in hp and "net_arch" not in hp


#: The ``<algo>-<hash>`` part of run keys written before the preset format changed (hyperparameters spelled with
#: ``noise_std`` and a top-level ``net_arch``), for timesteps 4000 and the quick budget's evaluation settings.
LEGACY_RUN_HASHES = {
    ("default", "hcmix"): "hcmix-1b096999", ("default", "ddpg"): "ddpg-f764c324", ("default", "sac"): "sac-25c3508a",
    ("paper", "vdn"): "vdn-afa295b0", ("paper", "td3"): "td3-0b551064", ("tuned", "hcmix"): "hcmix-236872bb",
    ("tuned", "qmix"): "qmix-cffb9d70", ("tuned", "ddpg"): "ddpg-e0a910f3",
}


@pytest.mark.parametrize(("source", "algo"), sorted(LEGACY_RUN_HASHES))
def test_run_directories_of_earlier_versions_keep_their_keys(source: str, algo: str, tmp_path: Path) -> None:
    """The preset format changed (constructor keywords); run keys did not, so a rerun finds (and skips) old runs."""
    ev = EvalSettings(n_episodes=10, curve_every=500, curve_episodes=5)
    spec = TrainSpec(algo=algo, config=TINY, hyperparams=resolve_preset(algo, source), hyperparams_source=source,
                     timesteps=4000, seed=0, eval=ev)
    assert spec.key.split("/")[2] == LEGACY_RUN_HASHES[(source, algo)]
    # a spec.json written by an earlier version loads into today's format, with the same key
    from sb3_hcmix.presets import legacy_spelling

    old = TrainSpec.from_dict({**spec.to_dict(), "hyperparams": legacy_spelling(spec.hyperparams)})
    assert old.hyperparams == spec.hyperparams and old.key == spec.key




# ============================================================================================== tables and plots
def _fake_metrics(spec: TrainSpec, ee: list[float]) -> dict:
    n = len(ee)
    layouts = np.random.default_rng(spec.seed).uniform(0, 2000, (n, 3, 2)).tolist()
    return {
        "key": spec.key, "algo": spec.algo, "seed": spec.seed, "train_wall_s": 10.0 + spec.seed,
        "learning_curve": [{"env_steps": 0, "deployment_ee_mbit_per_j": 1.0, "episode_ee_mbit_per_j": 0.5},
                           {"env_steps": 100, "deployment_ee_mbit_per_j": float(np.mean(ee)),
                            "episode_ee_mbit_per_j": 1.0}],
        "evaluation": {"seeds": list(range(n)), "deployment_ee_mbit_per_j": ee, "episode_ee_mbit_per_j": ee,
                       "episode_capacity_mbps": [1000.0] * n, "final_capacity_mbps": [1100.0] * n,
                       "episode_power_w": [700.0] * n, "final_power_w": [650.0] * n,
                       "final_layouts": layouts, "initial_layouts": layouts, "tx_power_w": [[20.0] * 3] * n},
    }


def test_aggregate_mean_and_t_interval_over_seeds(tmp_path: Path) -> None:
    from scipy import stats

    sweep = Sweep(name="t")
    hp = {"vdn": resolve_preset("vdn")}
    sweep.add_setting(TINY, ["vdn"], [0, 1, 2], 150, hp, "test", EVAL,
                      ReferenceSettings(n_random_layouts=10, optimizer_budget=None))
    ref = next(iter(sweep.references.values()))
    seed_means = [2.0, 3.0, 4.0]
    results = {s.key: _fake_metrics(s, [m - 0.5, m + 0.5]) for s, m in zip(sweep.train, seed_means)}
    results[ref.key] = {"seeds": [0, 1], "random_ee_mbit_per_j": [1.0, 1.0], "kmeans_ee_mbit_per_j": [5.0, 5.0],
                        "optimized_ee_mbit_per_j": [10.0, 10.0], "kmeans_layouts": [[[0, 0]] * 3] * 2,
                        "optimized_layouts": [[[0, 0]] * 3] * 2}
    rows, ref_rows = tables.aggregate(sweep.train, sweep.references, results)
    (row,) = rows
    assert row["n_seeds"] == 3 and row["ci_over"] == "seeds"
    assert row["deployment_ee_mean"] == pytest.approx(3.0)
    assert row["deployment_ee_ci95"] == pytest.approx(stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3))
    assert row["fraction_of_optimized_mean"] == pytest.approx(0.3)
    assert row["normalized_score_mean"] == pytest.approx(0.5)
    assert row["train_wall_s_mean"] == pytest.approx(11.0)
    assert row["learning_curve"]["env_steps"] == [0, 100]
    assert {r["reference"] for r in ref_rows} == {"random", "kmeans", "optimized"}
    text = tables.headline(rows, ref_rows)
    assert "VDN-DDPG" in text and "60% of k-means" in text

    paths = tables.write_results(tmp_path, "t", rows, ref_rows)
    assert "deployment_ee_ci95" in paths[0].read_text().splitlines()[0]
    assert read_json(paths[1])["rows"][0]["algo"] == "vdn"
    for path in (plots.plot_learning_curves(rows, ref_rows, tmp_path / "c.png"),
                 plots.plot_bars(rows, ref_rows, tmp_path / "b.png"),
                 plots.plot_deployment_maps({"vdn": results[sweep.train[0].key]}, results[ref.key], TINY,
                                            tmp_path / "m.png")):
        assert path.stat().st_size > 1000


def test_plot_figure_layouts(tmp_path: Path) -> None:
    def row(algo: str, x: float, series: str | None = None) -> dict:
        r = {"algo": algo, "x": x, "series": series}
        for name, *_ in tables.METRICS:
            r[f"{name}_mean"], r[f"{name}_ci95"] = float(x), 0.1
        return r

    fig3 = FIGURES["fig3"]
    rows3 = [row(a, x) for a in ("hcmix", "vdn") for x in fig3.x_values]
    assert plots.plot_figure(fig3, rows3, tmp_path / "fig3.png").stat().st_size > 1000
    fig5 = FIGURES["fig5"]
    rows5 = [row(a, x, s) for a in ("hcmix", "iddpg") for x in fig5.x_values for s in fig5.series_values]
    assert plots.plot_figure(fig5, rows5, tmp_path / "fig5.png", "deployment").stat().st_size > 1000


def test_execute_reference_is_cached(tmp_path: Path) -> None:
    spec = tiny_reference()
    data = execute_job(spec, tmp_path)
    assert len(data["kmeans_ee_mbit_per_j"]) == EVAL.n_episodes
    assert all(v is None for v in data["optimized_ee_mbit_per_j"])  # optimizer skipped -> NaN -> null
    assert execute_job(spec, tmp_path).get("skipped") is True
