"""Run directories, resumption, the local work queue, killed workers, tables and plots (the Ray cluster: test_ray.py)."""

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
from experiments.algorithms import resolve_preset
from experiments.execution import collect_results, execute_jobs
from experiments.jobs import execute_job
from experiments.rundir import DONE_FILE, cleanup_stale_tmp, is_done, load_result, read_json, write_json_atomic
from experiments.specs import EvalSettings, ReferenceSettings, ReferenceSpec, TrainSpec, setting_slug
from experiments.sweeps import FIGURES, Sweep

TINY = AeBSConfig(n_aebs=3, n_ues=20, max_steps=10).to_dict()
EVAL = EvalSettings(n_episodes=2, curve_every=100, curve_episodes=1)


def tiny_spec(algo: str = "vdn", seed: int = 0, timesteps: int = 150, **hp: object) -> TrainSpec:
    hyper = {**resolve_preset(algo), "learning_starts": 100, "batch_size": 32, **hp}
    return TrainSpec(algo=algo, config=TINY, hyperparams=hyper, hyperparams_source="test", timesteps=timesteps,
                     seed=seed, eval=EVAL)


def tiny_reference() -> ReferenceSpec:
    return ReferenceSpec(config=TINY, eval=EVAL,
                         references=ReferenceSettings(n_random_layouts=10, optimizer_starts=None))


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
    from sb3_hcmix.serialization import host_name

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".seed0.tmp-{host_name()}-{dead.pid}"
    alive = tmp_path / f".seed1.tmp-{host_name()}-{os.getpid()}"
    remote = tmp_path / f".seed2.tmp-otherhost-{dead.pid}"
    for d in (stale, alive, remote):
        d.mkdir()
    assert cleanup_stale_tmp(tmp_path) == 1
    assert not stale.exists() and alive.exists() and remote.exists()


def test_the_one_atomic_write_publishes_whole_files_and_its_leftovers_are_ours(tmp_path: Path) -> None:
    """``atomic_path``: published in one rename, nothing left behind on an interrupt, and a killed writer's temp file
    is recognised as ours (a stale one is cleaned up, and it never makes a run directory look foreign)."""
    from sb3_hcmix.serialization import TEMP_NAME_RE, atomic_path

    target = tmp_path / "metrics.json"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".json" and TEMP_NAME_RE.match(tmp.name)
        tmp.write_text("{}")
        assert not target.exists()  # nothing at the final name until the block ends
    assert target.read_text() == "{}"
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("{trunc")
        raise KeyboardInterrupt
    assert target.read_text() == "{}" and sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    leftover = tmp_path / tmp.name.replace(f"-{os.getpid()}-", f"-{dead.pid}-")
    leftover.write_text("{trunc")
    assert cleanup_stale_tmp(tmp_path) == 1 and not leftover.exists()


# ============================================================================================== resume
def test_resume_skips_finished_and_redoes_incomplete(tmp_path: Path) -> None:
    jobs = [tiny_reference(), tiny_spec(seed=0), tiny_spec(seed=1)]
    first = execute_jobs(jobs, tmp_path, progress=False, log=lambda m: None)
    assert first.ran == 3 and not first.failures
    runs = [tmp_path / j.key for j in jobs[1:]]
    assert all(is_done(r) for r in runs)
    stamps = [(r / DONE_FILE).stat().st_mtime_ns for r in runs]

    again = execute_jobs(jobs, tmp_path, progress=False, log=lambda m: None)
    assert again.ran == 0 and again.skipped == 3
    assert [(r / DONE_FILE).stat().st_mtime_ns for r in runs] == stamps

    # an incomplete directory (no done.json, e.g. copied half-way by hand) is redone; the finished one is untouched
    (runs[1] / DONE_FILE).unlink()
    (runs[1] / "metrics.json").write_text("{trunc")
    third = execute_jobs(jobs, tmp_path, progress=False, log=lambda m: None)
    assert third.ran == 1 and third.skipped == 2
    assert (runs[0] / DONE_FILE).stat().st_mtime_ns == stamps[0]
    assert is_done(runs[1]) and load_result(runs[1])["seed"] == 1
    assert not [p for p in runs[1].parent.iterdir() if p.name.startswith(".")]  # no temp or stale leftovers


def test_failed_run_is_reported_and_leaves_no_directory(tmp_path: Path) -> None:
    bad = tiny_spec(learning_rate="not-a-number")
    good = tiny_spec(seed=3)
    report = execute_jobs([bad, good], tmp_path, progress=False, log=lambda m: None)
    assert report.ran == 1 and [k for k, _ in report.failures] == [bad.key]
    assert not (tmp_path / bad.key).exists() and is_done(tmp_path / good.key)
    assert not [p for p in (tmp_path / bad.key).parent.iterdir()]


# ============================================================================================== killed worker
_SWEEP_SCRIPT = """
import json, sys
from experiments.specs import job_from_dict
from experiments.execution import execute_jobs
jobs = [job_from_dict(d) for d in json.load(open(sys.argv[1]))]
execute_jobs(jobs, sys.argv[2], workers=1, progress=False, log=print)
"""


def _run_and_kill_after_first(tmp_path: Path, jobs: list[TrainSpec]) -> None:
    spec_file = tmp_path / "jobs.json"
    spec_file.write_text(json.dumps([j.to_dict() for j in jobs]))
    script = tmp_path / "sweep.py"
    script.write_text(_SWEEP_SCRIPT)
    cmd = [sys.executable, str(script), str(spec_file), str(tmp_path / "out")]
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


def test_killed_worker_loses_no_finished_result(tmp_path: Path) -> None:
    jobs = [tiny_spec(seed=0, timesteps=120), tiny_spec(seed=1, timesteps=600)]
    _run_and_kill_after_first(tmp_path, jobs)
    out = tmp_path / "out"
    first = out / jobs[0].key
    assert is_done(first)
    metrics = load_result(first)
    assert metrics["seed"] == 0 and len(metrics["evaluation"]["deployment_ee_mbit_per_j"]) == 2
    from experiments.algorithms import load_model

    load_model("vdn", str(first / "model.zip"), device="cpu")  # the model file is intact
    stamp = (first / DONE_FILE).stat().st_mtime_ns

    report = execute_jobs(jobs, out, progress=False, log=lambda m: None)
    assert report.ran == 1, report
    assert (first / DONE_FILE).stat().st_mtime_ns == stamp
    assert is_done(out / jobs[1].key)
    assert not [p for p in (out / jobs[1].key).parent.iterdir() if p.name.startswith(".")]


def test_collect_results_reads_finished_jobs_only(tmp_path: Path) -> None:
    done, missing = tiny_reference(), tiny_spec()
    write_json_atomic(tmp_path / done.key, {"key": done.key, "random_ee_mbit_per_j": [1.0]})
    (tmp_path / missing.key).mkdir(parents=True)  # a run directory without done.json: unfinished
    assert collect_results([done, missing], tmp_path) == {done.key: {"key": done.key, "random_ee_mbit_per_j": [1.0]}}


# ============================================================================================== sweeps
def test_reproduce_sweeps_share_settings_and_follow_the_paper() -> None:
    from experiments.reproduce import build_reproduce_sweep, parse_figures
    from experiments.sweeps import ExperimentOptions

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


def test_compare_paper_budget_trains_long_runs_with_the_long_preset() -> None:
    """compare --budget paper: 100k steps on 16 copies with ``long``; --hyperparams still wins; reproduce: default."""
    from experiments.compare import build_compare_sweep
    from experiments.reproduce import build_reproduce_sweep
    from experiments.sweeps import ExperimentOptions

    sweep, info = build_compare_sweep(ExperimentOptions(budget="paper", algos=["hcmix", "iddpg"]))
    assert info["hyperparams"] == "long" and len(sweep.train) == 2 * 5
    for spec in sweep.train:
        assert spec.timesteps == 100_000 and spec.n_envs == 16
        assert spec.hyperparams == resolve_preset(spec.algo, "long")
    chosen, info = build_compare_sweep(ExperimentOptions(budget="paper", algos=["vdn"], hyperparams="default"))
    assert info["hyperparams"] == "default" and chosen.train[0].hyperparams == resolve_preset("vdn")
    quick, _ = build_compare_sweep(ExperimentOptions(budget="quick", algos=["vdn"]))
    assert quick.train[0].hyperparams == resolve_preset("vdn") and quick.train[0].n_envs == 4
    changing, _ = build_compare_sweep(ExperimentOptions(budget="paper", algos=["vdn"], hyperparams="resampled"))
    assert changing.train[0].hyperparams == resolve_preset("vdn", "resampled", n_envs=16)  # scaled to the 16 copies
    figure, _ = build_reproduce_sweep(["fig4"], ExperimentOptions(budget="paper", algos=["vdn"], obs_modes=["paper"]))
    assert {spec.timesteps for spec in figure.train} == {30_000}
    assert all(spec.hyperparams == resolve_preset("vdn") for spec in figure.train)


def test_resolve_preset_sources(tmp_path: Path) -> None:
    assert resolve_preset("hcmix", "paper")["learning_rate"] == 0.01
    from sb3_hcmix import get_preset

    assert resolve_preset("qmix", "resampled") == get_preset("resampled")
    assert resolve_preset("vdn", "resampled", n_envs=16) == get_preset("resampled", n_envs=16)
    assert resolve_preset("vdn", "default", n_envs=16) == resolve_preset("vdn")  # only resampled is per env step
    with pytest.raises(ValueError, match="'resampled' is for"):
        resolve_preset("iddpg", "resampled")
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
def test_run_keys_follow_what_defines_the_run() -> None:
    """Two spellings of one preset share a key; another hyperparameter, budget or number of copies does not."""
    ev = EvalSettings(n_episodes=10, curve_every=500, curve_episodes=5)

    def key(**changes: object) -> str:
        fields = dict(algo="ddpg", config=TINY, hyperparams={"action_noise_sigma": 0.2, "policy_kwargs": {"net_arch": [16]}},
                      hyperparams_source="default", timesteps=4000, seed=0, eval=ev) | changes
        return TrainSpec(**fields).key

    assert key(hyperparams={"noise_std": 0.2, "net_arch": [16]}) == key()  # the spelling the preset reader accepts
    assert len({key(), key(hyperparams={"action_noise_sigma": 0.3}), key(timesteps=4001), key(n_envs=2),
                key(seed=1)}) == 5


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
                      ReferenceSettings(n_random_layouts=10, optimizer_starts=None))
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


def test_aggregate_time_to_kmeans_on_the_curve_episodes() -> None:
    """The first curve point at or above k-means' EE on the curve's own episodes, averaged over the seeds that
    reach it, with the training steps, wall and CPU seconds that point carries."""
    ev = EvalSettings(n_episodes=2, curve_every=100, curve_episodes=1)
    sweep = Sweep(name="t")
    sweep.add_setting(TINY, ["vdn"], [0, 1, 2], 200, {"vdn": resolve_preset("vdn")}, "test", ev,
                      ReferenceSettings(n_random_layouts=10, optimizer_starts=None))
    ref = next(iter(sweep.references.values()))
    curves = [[(0, 1.0, 0.0), (100, 5.5, 4.0), (200, 6.5, 8.0)],   # 5.5 >= 5.0 (episode 1's k-means, not the mean 6.0)
              [(0, 1.0, 0.0), (100, 4.0, 5.0), (200, 5.0, 10.0)],  # equal counts as reached
              [(0, 1.0, 0.0), (100, 2.0, 5.0), (200, 3.0, 10.0)]]  # never
    results = {}
    for spec, curve in zip(sweep.train, curves):
        metrics = _fake_metrics(spec, [3.0, 3.0])
        metrics["evaluation"]["seeds"] = [ev.seed, ev.seed + 1]
        metrics["learning_curve"] = [{"env_steps": s, "deployment_ee_mbit_per_j": e, "episode_ee_mbit_per_j": e,
                                      "train_cpu_s": c, "train_wall_s": 2 * c} for s, e, c in curve]
        results[spec.key] = metrics
    results[ref.key] = {"seeds": [ev.seed, ev.seed + 1], "random_ee_mbit_per_j": [1.0, 1.0],
                        "kmeans_ee_mbit_per_j": [5.0, 7.0], "optimized_ee_mbit_per_j": [10.0, 10.0]}
    (row,), _ = tables.aggregate(sweep.train, sweep.references, results)
    assert row["kmeans_reached"] == 2
    assert row["steps_to_kmeans_mean"] == pytest.approx(150.0)
    assert row["train_cpu_s_to_kmeans_mean"] == pytest.approx(7.0)
    assert row["train_wall_s_to_kmeans_mean"] == pytest.approx(14.0)
    assert tables._reach_cell(row).startswith("2/3: 7")
    # references of other episodes give no threshold, so no seed counts as reaching it
    results[ref.key]["seeds"] = [0, 1]
    (row,), _ = tables.aggregate(sweep.train, sweep.references, results)
    assert row["kmeans_reached"] == 0 and math.isnan(row["steps_to_kmeans_mean"])


def test_first_reach_on_a_curve_without_times() -> None:
    curve = [{"env_steps": 200, "deployment_ee_mbit_per_j": 4.0}, {"env_steps": 100, "deployment_ee_mbit_per_j": 3.0}]
    reached = tables.first_reach(curve, 3.5)
    assert reached["steps_to_kmeans"] == 200 and math.isnan(reached["train_cpu_s_to_kmeans"])
    assert tables.first_reach(curve, 4.5) is None and tables.first_reach(curve, math.nan) is None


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
