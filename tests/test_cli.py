"""The ``sb3-hcmix`` command line end to end on a tiny configuration, and its option validation."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments.cli import main
from experiments.rundir import is_done, read_json

#: 3 AeBSs, 20 UEs, 10-step episodes: a few hundred steps train in seconds.
TINY = ["--n-aebs", "3", "--n-ues", "20", "--max-steps", "10"]


@pytest.fixture()
def fast_hp(tmp_path: Path) -> str:
    """A hyperparameter file (flat dict: every algorithm) that starts learning after 100 steps with small batches."""
    path = tmp_path / "hp.json"
    path.write_text(json.dumps({"learning_starts": 100, "batch_size": 32}))
    return str(path)


def _exit_code(argv: list[str]) -> int:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return int(exc.value.code)


# ============================================================================================== help
def test_help_of_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--help"], ["train", "--help"], ["evaluate", "--help"], ["compare", "--help"],
                 ["reproduce", "--help"], ["tune", "--help"]):
        assert _exit_code(argv) == 0, argv
        out = capsys.readouterr().out
        assert "usage: sb3-hcmix" in out, argv
    _exit_code(["compare", "--help"])
    text = capsys.readouterr().out
    assert "--budget" in text and "quick" in text and "--workers" in text and "--ray-address" in text


def test_real_subprocess_help() -> None:
    """The installed entry point (or ``python -m experiments.cli``) runs in a fresh process."""
    script = Path(sys.executable).with_name("sb3-hcmix")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "experiments.cli"]
    res = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "compare" in res.stdout and "reproduce" in res.stdout
    res = subprocess.run([sys.executable, "-m", "experiments.cli", "train", "--algo", "nope", "--out", "x"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "--algo" in res.stderr and "invalid choice" in res.stderr


# ============================================================================================== validation
@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["train", "--algo", "foo", "--out", "x"], "--algo"),
        (["train", "--algo", "vdn", "--timesteps", "-5", "--out", "x"], "--timesteps"),
        (["train", "--algo", "vdn", "--timesteps", "ten", "--out", "x"], "--timesteps"),
        (["train", "--algo", "vdn", "--out", "x", "--n-aebs", "0"], "--n-aebs"),
        (["train", "--algo", "vdn", "--out", "x", "--scenario", "mars"], "--scenario"),
        (["train", "--algo", "vdn", "--out", "x", "--tx-power-mean-w", "-1"], "--tx-power-mean-w"),
        (["train", "--algo", "vdn", "--out", "x", "--env-set", "nonsense=1"], "--env-set"),
        (["train", "--algo", "vdn", "--out", "x", "--hyperparams", "no-such-file.json"], "--hyperparams"),
        (["compare", "--algos", "hcmix,foo"], "--algos"),
        (["compare", "--seeds", "0"], "--seeds"),
        (["compare", "--workers", "0"], "--workers"),
        (["compare", "--budget", "huge"], "--budget"),
        (["compare", "--n-ues", "0"], "--n-ues"),
        (["compare", "--ray-address", "no-port"], "--ray-address"),
        (["reproduce", "fig9"], "FIGURE"),
        (["evaluate", "/no/such/run"], "DIR"),
    ],
)
def test_invalid_options_exit_2_naming_the_option(argv: list[str], needle: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert needle in err, err
    assert "error" in err


# ============================================================================================== end to end
def test_train_evaluate_compare_end_to_end(tmp_path: Path, fast_hp: str, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--timesteps", "300", "--seed", "0", "--out", str(run),
                 "--hyperparams", fast_hp, "--eval-episodes", "3", "--no-progress", *TINY]) == 0
    assert is_done(run)
    for name in ("model.zip", "metrics.json", "config.json", "spec.json", "done.json"):
        assert (run / name).is_file(), name
    metrics = read_json(run / "metrics.json")
    assert metrics["timesteps"] == 300 and len(metrics["evaluation"]["deployment_ee_mbit_per_j"]) == 3
    curve = metrics["learning_curve"]
    assert len(curve) >= 3  # start, periodic points, end
    # each point says what training had cost by then, the curve's evaluations not counted
    cpu = [p["train_cpu_s"] for p in curve]
    wall = [p["train_wall_s"] for p in curve]
    assert cpu[0] == pytest.approx(0.0, abs=0.05) and cpu == sorted(cpu) and wall == sorted(wall)
    assert wall[-1] == pytest.approx(metrics["train_wall_s"], rel=0.1, abs=0.5)
    assert read_json(run / "config.json")["n_aebs"] == 3
    out = capsys.readouterr().out
    assert "VDN-DDPG" in out and "deployment EE" in out

    # evaluate: the trained model against the three references on the same episodes
    assert main(["evaluate", str(run), "--episodes", "2", "--random-layouts", "20", "--optimizer-starts", "1",
                 "--optimizer-time-limit", "2"]) == 0
    out = capsys.readouterr().out
    for needle in ("Deployment EE", "Episode EE", "Capacity", "Energy", "k-means", "Optimized", "Normalised score",
                   "Energy-aware flight to k-means: episode EE"):
        assert needle in out, needle
    ev = read_json(run / "evaluation.json")
    assert ev["summary"]["metrics"]["kmeans_ee_mbit_per_j"]["mean"] > 0

    # rerunning train with the same options is a no-op; different options on the same --out are refused
    mtime = (run / "done.json").stat().st_mtime_ns
    assert main(["train", "--algo", "vdn", "--timesteps", "300", "--seed", "0", "--out", str(run),
                 "--hyperparams", fast_hp, "--eval-episodes", "3", "--no-progress", *TINY]) == 0
    assert (run / "done.json").stat().st_mtime_ns == mtime
    assert _exit_code(["train", "--algo", "vdn", "--timesteps", "301", "--out", str(run), *TINY]) == 2
    capsys.readouterr()

    # compare: 2 algorithms, 1 seed, a few hundred steps, 2 worker processes
    out_dir = tmp_path / "cmp"
    assert main(["compare", "--budget", "quick", "--algos", "vdn,iddpg", "--seeds", "1", "--timesteps", "200",
                 "--hyperparams", fast_hp, "--eval-episodes", "2", "--workers", "2", "--out", str(out_dir),
                 "--no-progress", *TINY]) == 0
    out = capsys.readouterr().out
    assert "VDN-DDPG" in out and "IDDPG" in out and "Best deployment" in out
    for name in ("compare.csv", "compare.json", "learning_curves.png", "deployment_ee.png", "deployment_maps.png",
                 "ue_rate_cdf.png"):
        assert (out_dir / name).is_file() and (out_dir / name).stat().st_size > 0, name
    doc = read_json(out_dir / "compare.json")
    assert {r["algo"] for r in doc["rows"]} == {"vdn", "iddpg"}
    assert {r["reference"] for r in doc["references"]} == {"random", "kmeans", "kmeans_snapped",
                                                           "kmeans_snapped_best", "optimized", "heuristic_kmeans",
                                                           "heuristic_kmeans_snapped", "heuristic_optimized"}
    # what the users get, for learners and references alike (issue 20)
    assert "Coverage" in out and "Jain's index" in out and "reference: k-means snapped" in out
    for r in (*doc["rows"], *doc["references"]):
        assert 0.0 <= r["coverage_mean"] <= 1.0 and 0.0 < r["jain_index_mean"] <= 1.0 and r["p5_rate_mean"] >= 0.0
    # the heuristic flights carry an episode EE (flight included), the reference the learners' episode EE needs
    assert all(r["episode_ee_mean"] > 0 for r in doc["references"] if r["reference"] == "heuristic_kmeans")
    header = (out_dir / "compare.csv").read_text().splitlines()[0]
    for col in ("deployment_ee_mean", "deployment_ee_ci95", "episode_ee_mean", "capacity_mean", "energy_mean",
                "fraction_of_optimized_mean", "normalized_score_mean", "train_wall_s_mean", "coverage_mean",
                "jain_index_mean", "median_rate_mean", "p5_rate_mean", "objective_mean",
                "fraction_of_optimized_objective_mean"):
        assert col in header, col

    # the same command again: everything finished, nothing retrained
    dones = sorted(out_dir.glob("runs/*/*/seed*/done.json"))
    assert len(dones) == 2
    stamps = [p.stat().st_mtime_ns for p in dones]
    assert main(["compare", "--budget", "quick", "--algos", "vdn,iddpg", "--seeds", "1", "--timesteps", "200",
                 "--hyperparams", fast_hp, "--eval-episodes", "2", "--out", str(out_dir), "--no-progress",
                 *TINY]) == 0
    assert [p.stat().st_mtime_ns for p in dones] == stamps
    assert "0 run(s) executed" in capsys.readouterr().out


def test_reproduce_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """fig6 (number of beams) with one algorithm, no learning: the sweep, its table, CSV/JSON and plot."""
    out_dir = tmp_path / "rep"
    assert main(["reproduce", "fig6", "--algos", "vdn", "--seeds", "1", "--timesteps", "20", "--eval-episodes", "1",
                 "--no-optimizer", "--out", str(out_dir), "--no-progress", "--n-aebs", "3", "--n-ues", "20",
                 "--max-steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "fig6" in out and "n_beams=10" in out
    for name in ("fig6.png", "fig6_deployment.png", "fig6.csv", "fig6.json"):
        assert (out_dir / name).is_file(), name
    doc = read_json(out_dir / "fig6.json")
    # the paper's observation mode (its figure) and the local mode beside it
    assert sorted((r["algo"], r["x"]) for r in doc["rows"]) == sorted(
        (algo, x) for algo in ("vdn", "vdn+local") for x in (1, 2, 4, 6, 8, 10))
    assert "VDN-DDPG (local obs)" in out


def test_reproduce_trains_on_n_envs_copies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``reproduce --n-envs 2``: every run's spec says 2 copies, and its model trained on them."""
    out_dir = tmp_path / "rep"
    assert main(["reproduce", "fig6", "--algos", "vdn", "--seeds", "1", "--timesteps", "20", "--eval-episodes", "1",
                 "--no-optimizer", "--out", str(out_dir), "--no-progress", "--n-aebs", "3", "--n-ues", "20",
                 "--max-steps", "5", "--obs-mode", "local", "--n-envs", "2"]) == 0
    capsys.readouterr()
    specs = [read_json(p) for p in out_dir.glob("runs/**/spec.json")]
    assert specs and all(s["n_envs"] == 2 for s in specs)
    assert _exit_code(["reproduce", "fig6", "--n-envs", "0"]) == 2
    assert "--n-envs" in capsys.readouterr().err


def test_tune_subcommand_is_wired(capsys: pytest.CaptureFixture[str]) -> None:
    """``tune`` calls the tuning package (here: list the search spaces), or explains why it cannot."""
    code = main(["tune", "--list-spaces"])
    out, err = capsys.readouterr()
    if code == 2:
        assert "tuning" in err
    else:
        assert code == 0 and out.strip()


def test_keyboard_interrupt_leaves_no_partial_run(tmp_path: Path, fast_hp: str, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Ctrl-C during training: exit code 130, no final directory, no temp directory left behind."""
    import experiments.training as training

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "evaluation_payload", interrupted)
    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--timesteps", "50", "--out", str(run), "--eval-episodes", "1",
                 "--no-progress", *TINY]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert not run.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hp.json"]


def test_readme_main_command_is_documented(capsys: pytest.CaptureFixture[str]) -> None:
    """The README's main job is ``sb3-hcmix compare --budget quick``; the CLI must accept exactly that."""
    from experiments.cli import _experiment_options, build_parser

    parser = build_parser()
    args = parser.parse_args(["compare", "--budget", "quick"])
    assert args.command == "compare" and args.budget == "quick"
    sub = parser._subparsers._group_actions[0].choices["compare"]
    assert _experiment_options(parser.parse_args(["compare", "--budget", "paper"]), sub).budget == "paper"
    assert _experiment_options(parser.parse_args(["compare"]), sub).budget == "quick"


# ============================================================================================== nothing a user owns is lost
def test_train_refuses_a_folder_that_is_not_a_run_and_leaves_it_untouched(tmp_path: Path, fast_hp: str,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "thesis.txt").write_text("four years of work")
    code = _exit_code(["train", "--algo", "vdn", "--timesteps", "20", "--out", str(folder), "--hyperparams", fast_hp,
                       "--eval-episodes", "1", "--no-progress", *TINY])
    err = capsys.readouterr().err
    assert code == 2 and "--out" in err and "left untouched" in err and "Traceback" not in err
    assert sorted(p.name for p in folder.iterdir()) == ["thesis.txt"]
    assert (folder / "thesis.txt").read_text() == "four years of work"
    # the API refuses as well (a sweep's run key holding someone else's files)
    from experiments.specs import TrainSpec
    from experiments.training import execute_train

    spec = TrainSpec(algo="vdn", config={"n_aebs": 3, "n_ues": 20, "max_steps": 10}, hyperparams={},
                     hyperparams_source="test", timesteps=20, seed=0)
    with pytest.raises(FileExistsError, match="left untouched"):
        execute_train(spec, folder)
    assert (folder / "thesis.txt").read_text() == "four years of work"


def test_train_force_keeps_a_users_file_inside_a_run(tmp_path: Path, fast_hp: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    argv = ["train", "--algo", "vdn", "--timesteps", "20", "--out", str(run), "--hyperparams", fast_hp,
            "--eval-episodes", "1", "--no-progress", *TINY]
    assert main(argv) == 0
    (run / "notes.txt").write_text("mine")
    assert _exit_code([*argv, "--force"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert (run / "notes.txt").read_text() == "mine" and is_done(run)


def test_train_out_dot_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert _exit_code(["train", "--algo", "vdn", "--timesteps", "20", "--out", ".", *TINY]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "current directory" in err and "Traceback" not in err


def test_compare_refuses_an_output_folder_that_is_not_ours(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "papers"
    folder.mkdir()
    (folder / "compare.csv").write_text("my own table")
    (folder / "draft.tex").write_text("x")
    for argv in (["compare", "--algos", "vdn", "--seeds", "1", "--timesteps", "20", "--no-optimizer"],
                 ["reproduce", "fig6", "--algos", "vdn", "--seeds", "1", "--timesteps", "20", "--no-optimizer"]):
        assert _exit_code([*argv, "--out", str(folder), "--no-progress", *TINY]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and "draft.tex" in err
    assert sorted(p.name for p in folder.iterdir()) == ["compare.csv", "draft.tex"]
    assert (folder / "compare.csv").read_text() == "my own table"


# ============================================================================================== interrupts
def _session_pids(sid: int) -> list[int]:
    """Live (non-zombie) processes of session ``sid`` (the command and everything it started)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if fields[0] != "Z" and int(fields[3]) == sid:  # state, ppid, pgrp, session
            out.append(int(entry.name))
    return out


def _start_compare_with_two_workers(tmp_path: Path, fast_hp: str) -> tuple[subprocess.Popen, Path]:
    import os

    out = tmp_path / "cmp"
    cmd = [sys.executable, "-m", "experiments.cli", "compare", "--algos", "vdn", "--seeds", "3", "--timesteps", "3000",
           "--hyperparams", fast_hp, "--eval-episodes", "1", "--no-optimizer", "--workers", "2", "--out", str(out),
           "--no-progress", *TINY]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "SB3_HCMIX_TORCH_THREADS": "1"})
    deadline = time.time() + 120
    while len(list(out.glob("runs/*/*/.seed*.tmp-*"))) < 2:  # both workers are training
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, "the workers did not start training in time"
        time.sleep(0.1)
    return proc, out


def _wait_session_empty(sid: int, timeout_s: float) -> list[int]:
    deadline = time.time() + timeout_s
    while (left := _session_pids(sid)) and time.time() < deadline:
        time.sleep(0.2)
    return left


@pytest.mark.parametrize("signum", [15, 2], ids=["SIGTERM", "SIGINT"])
def test_compare_with_two_workers_interrupted_exits_cleanly(tmp_path: Path, fast_hp: str, signum: int) -> None:
    """A signal to the command alone: exit 128 + signum within seconds, no traceback, no process left, no partial
    run under a final name and no temp directory left behind."""
    import os

    proc, out = _start_compare_with_two_workers(tmp_path, fast_hp)
    t0 = time.time()
    os.kill(proc.pid, signum)
    _stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err
    assert time.time() - t0 < 30
    assert "Traceback" not in err and "Error" not in err, err
    assert "interrupted" in err
    assert _wait_session_empty(proc.pid, 15) == []
    for run in out.glob("runs/*/*/seed*"):
        assert is_done(run), run
    assert list(out.glob("runs/*/*/.seed*.tmp-*")) == []


def test_compare_workers_die_with_a_killed_parent(tmp_path: Path, fast_hp: str) -> None:
    import os
    import signal

    proc, _out = _start_compare_with_two_workers(tmp_path, fast_hp)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert _wait_session_empty(proc.pid, 20) == [], "pool workers outlived their killed parent"


def test_unreachable_ray_cluster_is_a_one_line_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a free port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "never"
    assert _exit_code(["compare", "--ray-address", f"127.0.0.1:{port}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--ray-address" in err and "no Ray cluster reachable" in err and "Traceback" not in err
    assert not out.exists()  # refused before anything is written


# ============================================================================================== hyperparameters up front
@pytest.mark.parametrize(("content", "needle"), [
    ({"bogus_param": 1}, "bogus_param=1"),
    ({"learning_rate": "abc"}, "learning_rate='abc'"),
    ({"learning_rate": -1}, "learning_rate=-1"),
    ({"tensorboard_log": "logs"}, "tensorboard_log='logs'"),
    ({"batch_size": -1}, "batch_size=-1"),
])
def test_bad_hyperparameter_content_is_one_line_naming_key_and_value(tmp_path: Path, content: dict, needle: str,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    hp = tmp_path / "bad.json"
    hp.write_text(json.dumps(content))
    run = tmp_path / "run"
    assert _exit_code(["train", "--algo", "vdn", "--timesteps", "20", "--out", str(run), "--hyperparams", str(hp),
                       "--no-progress", *TINY]) == 2
    err = capsys.readouterr().err
    assert needle in err and "--hyperparams" in err and "Traceback" not in err
    assert err.count("error:") == 1 and not run.exists()
    out = tmp_path / "cmp"
    assert _exit_code(["compare", "--algos", "vdn,iddpg", "--seeds", "1", "--timesteps", "20", "--hyperparams", str(hp),
                       "--out", str(out), "--no-progress", *TINY]) == 2
    assert needle in capsys.readouterr().err and not out.exists()


def test_env_set_errors_blame_env_set_not_the_named_option(capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(["train", "--algo", "vdn", "--out", "x", "--env-set", "n_aebs=1e400"]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]  # the error line (the usage above names every option)
    assert "--env-set n_aebs" in line and "--n-aebs" not in line
    assert _exit_code(["train", "--algo", "vdn", "--out", "x", "--n-aebs", "0"]) == 2
    assert "argument --n-aebs" in capsys.readouterr().err.strip().splitlines()[-1]


def test_evaluate_a_run_with_a_damaged_or_missing_model_is_one_line(tmp_path: Path, fast_hp: str,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--timesteps", "20", "--out", str(run), "--hyperparams", fast_hp,
                 "--eval-episodes", "1", "--no-progress", *TINY]) == 0
    capsys.readouterr()
    (run / "model.zip").write_bytes(b"PK\x03\x04 not really a zip")
    assert _exit_code(["evaluate", str(run), "--episodes", "1", "--no-optimizer"]) == 2
    err = capsys.readouterr().err
    assert "model.zip" in err and "damaged" in err and "Traceback" not in err
    (run / "model.zip").unlink()
    assert _exit_code(["evaluate", str(run), "--episodes", "1", "--no-optimizer"]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "model.zip.zip" not in err


def test_readme_warns_that_model_files_are_code_and_documents_password_sources() -> None:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "`model.zip` files are code" in text and "trusted source" in text
    assert "PGPASSWORD" in text and "--storage-env" in text


# ============================================================================================== issue 13: train options
def test_train_params_reach_the_saved_model_over_a_yaml_preset(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """--params KEY=VALUE (and the zoo's KEY:VALUE) override a YAML hyperparameter file; read back from model.zip."""
    from experiments.algorithms import load_model

    hp = tmp_path / "hp.yml"
    hp.write_text("learning_starts: 100\nbatch_size: 32\ngamma: 0.9\n")
    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--timesteps", "150", "--out", str(run), "--hyperparams", str(hp),
                 "--params", "gamma=0.95", "learning_rate:3e-4", "net_arch=[16,16]", "--eval-episodes", "1",
                 "--no-progress", *TINY]) == 0
    model = load_model("vdn", str(run / "model.zip"), device="cpu")
    assert model.gamma == 0.95 and model.batch_size == 32 and model.learning_starts == 100  # params over the file
    assert model.learning_rate == 3e-4 and model.policy_kwargs["net_arch"] == [16, 16]
    assert "gamma=0.95" in read_json(run / "spec.json")["hyperparams_source"]
    assert "warning" not in capsys.readouterr().err  # 150 steps > learning_starts 100


@pytest.mark.parametrize(("params", "needle"), [
    (["bogus=1"], "bogus=1"),
    (["gamma=7"], "gamma=7"),
    (["batch_size=big"], "batch_size='big'"),
    (["gamma"], "'gamma'"),
])
def test_bad_params_are_one_line_naming_params(tmp_path: Path, params: list[str], needle: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    for command in (["train", "--algo", "vdn", "--out", str(run)],
                    ["compare", "--algos", "vdn", "--seeds", "1", "--out", str(tmp_path / "cmp")]):
        assert _exit_code([*command, "--timesteps", "20", "--params", *params, "--no-progress", *TINY]) == 2
        err = capsys.readouterr().err
        line = err.strip().splitlines()[-1]
        assert "argument --params" in line and needle in line and "Traceback" not in err, line
        assert err.count("error:") == 1
    assert not run.exists() and not (tmp_path / "cmp").exists()


def test_train_below_learning_starts_warns_with_both_numbers(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--timesteps", "30", "--out", str(run), "--eval-episodes", "1",
                 "--no-progress", *TINY]) == 0  # default preset: learning_starts 1000
    err = capsys.readouterr().err
    assert "timesteps 30 <= learning_starts 1000" in err and "no gradient step" in err



def test_train_with_a_preset_tuned_on_another_configuration_warns(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The shipped joint-DDPG preset was tuned in the paper mode: using it in the local mode says so (and still runs)."""
    run = tmp_path / "run"
    assert main(["train", "--algo", "ddpg", "--hyperparams", "tuned", "--timesteps", "30", "--out", str(run),
                 "--eval-episodes", "1", "--no-progress", *TINY]) == 0
    err = capsys.readouterr().err
    assert "was tuned on another configuration" in err and "obs_mode='paper' (this run: 'local')" in err


def test_train_with_the_resampled_preset_scales_it_to_the_copies(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """--hyperparams resampled on --n-envs 4: the many-copies settings, one gradient step per vector step (4 env
    steps), the saved model's; an algorithm it was not measured for is one argparse error naming --hyperparams."""
    from experiments.algorithms import load_model

    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--hyperparams", "resampled", "--n-envs", "4", "--timesteps", "200",
                 "--params", "learning_starts=100", "--out", str(run), "--eval-episodes", "1", "--no-progress",
                 *TINY]) == 0
    model = load_model("vdn", str(run / "model.zip"), device="cpu")
    assert model.train_freq.frequency == 1 and model.gradient_steps == 1 and not model.policy.critic_layer_norm
    capsys.readouterr()
    assert _exit_code(["train", "--algo", "ippo", "--hyperparams", "resampled", "--timesteps", "20", "--out",
                       str(tmp_path / "bad"), "--no-progress", *TINY]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "argument --hyperparams" in line and "'resampled' is for" in line, line


def test_cli_without_the_tune_and_cluster_extras(tmp_path: Path) -> None:
    """The README's main job installs only [experiments]: without optuna and ray every command but tune parses, and
    tune says in one line what to install (this was a traceback when the tune parser imported optuna)."""
    blocked = ("import sys; sys.modules['optuna'] = None; sys.modules['ray'] = None; "
               "from experiments.cli import main; sys.exit(main(sys.argv[1:]))")
    for command in ("train", "evaluate", "compare", "reproduce"):
        res = subprocess.run([sys.executable, "-c", blocked, command, "--help"], capture_output=True, text=True,
                             cwd=tmp_path)
        assert res.returncode == 0 and "usage: sb3-hcmix" in res.stdout, res.stderr
    res = subprocess.run([sys.executable, "-c", blocked, "tune", "--algo", "vdn", "--max-trials", "1"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.strip().splitlines()[-1].endswith("pip install 'sb3-hcmix[tune]'"), res.stderr
    res = subprocess.run([sys.executable, "-c", blocked, "train", "--algo", "vdn", "--out", "x", "--bogus", "1"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2 and "unrecognized arguments: --bogus 1" in res.stderr

def test_train_checkpoints_tensorboard_device_verbose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--checkpoint-every saves models and replay buffers inside the run; --tensorboard-log writes event files."""
    run, logs = tmp_path / "run", tmp_path / "tb"
    assert main(["train", "--algo", "vdn", "--timesteps", "120", "--out", str(run), "--params", "learning_starts=50",
                 "batch_size=16", "--checkpoint-every", "50", "--tensorboard-log", str(logs), "--device", "cpu",
                 "--verbose", "1", "--eval-episodes", "1", "--no-progress", *TINY]) == 0
    assert is_done(run)
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert names == ["model_100_steps.zip", "model_50_steps.zip", "model_replay_buffer_100_steps.pkl",
                     "model_replay_buffer_50_steps.pkl"]
    assert list(logs.glob("vdn-seed0_*/events.out.tfevents.*"))
    assert "Using cpu device" in capsys.readouterr().out  # --verbose 1 and --device reach SB3
    assert _exit_code(["train", "--algo", "vdn", "--out", str(run), "--device", "gpu0"]) == 2
    assert "argument --device" in capsys.readouterr().err


def test_interrupted_run_keeps_its_checkpoints_and_the_rerun_replaces_them(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    import experiments.training as training

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    argv = ["train", "--algo", "vdn", "--timesteps", "60", "--out", str(tmp_path / "run"), "--params",
            "learning_starts=20", "batch_size=8", "--checkpoint-every", "30", "--eval-episodes", "1", "--no-progress",
            *TINY]
    with monkeypatch.context() as m:
        m.setattr(training, "evaluation_payload", interrupted)
        assert main(argv) == 130
    run = tmp_path / "run"
    assert not is_done(run) and (run / "checkpoints" / "model_60_steps.zip").is_file()
    assert not (run / "model.zip").exists()
    assert main(argv) == 0  # unfinished: redone, and the finished run replaces it
    assert is_done(run) and (run / "checkpoints" / "model_30_steps.zip").is_file()
    capsys.readouterr()


def test_evaluate_shows_a_progress_bar_of_the_references(tmp_path: Path, fast_hp: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["train", "--algo", "vdn", "--timesteps", "20", "--out", str(run), "--eval-episodes", "2",
                 "--no-progress", *TINY]) == 0
    capsys.readouterr()
    ref = ["--random-layouts", "5", "--no-optimizer"]
    assert main(["evaluate", str(run), *ref, "--progress"]) == 0
    assert "references" in capsys.readouterr().err  # the bar, forced on although pytest is not a terminal
    assert main(["evaluate", str(run), "--episodes", "1", *ref, "--no-progress"]) == 0
    assert "references" not in capsys.readouterr().err


def test_tensorboard_log_inside_the_run_directory_is_refused(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert _exit_code(["train", "--algo", "vdn", "--out", str(run), "--tensorboard-log", str(run / "tb"), *TINY]) == 2
    assert "argument --tensorboard-log" in capsys.readouterr().err and not run.exists()
