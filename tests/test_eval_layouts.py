"""The command line of issue 9: ``train --n-envs`` (one batched simulation) and ``evaluate --eval-layouts held-out``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.cli import main
from experiments.rundir import read_json
from experiments.specs import TrainSpec

TINY = ["--n-aebs", "3", "--n-ues", "20", "--max-steps", "10"]


def _run(argv: list[str]) -> int:
    """The exit status of ``sb3-hcmix argv`` (returned, or raised by argparse)."""
    try:
        return int(main(argv) or 0)
    except SystemExit as exc:
        return int(exc.code)


def _train(tmp_path: Path, out: str, *extra: str) -> Path:
    hp = tmp_path / "hp.json"
    hp.write_text(json.dumps({"learning_starts": 60, "batch_size": 32}))
    run = tmp_path / out
    assert _run(["train", "--algo", "vdn", "--timesteps", "120", "--out", str(run), "--hyperparams", str(hp),
                 "--eval-episodes", "2", "--curve-every", "0", "--no-progress", *TINY, *extra]) == 0
    return run


def test_train_n_envs_is_recorded_and_keys_of_one_copy_are_unchanged(tmp_path: Path) -> None:
    run = _train(tmp_path, "run4", "--n-envs", "4")
    spec = read_json(run / "spec.json")
    assert spec["n_envs"] == 4 and spec["timesteps"] == 120
    assert read_json(run / "metrics.json")["timesteps"] == 120
    one = TrainSpec.from_dict({**spec, "n_envs": 1})
    old = {k: v for k, v in spec.items() if k != "n_envs"}  # a spec.json written before the option
    assert TrainSpec.from_dict(old).key == one.key != TrainSpec.from_dict(spec).key


def test_train_n_envs_is_validated(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["train", "--algo", "vdn", "--out", str(tmp_path / "r"), "--n-envs", "0", *TINY]) == 2
    err = capsys.readouterr().err
    assert "--n-envs" in err and "Traceback" not in err


def test_evaluate_held_out_layouts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _train(tmp_path, "run")
    capsys.readouterr()
    before = (run / "evaluation.json").read_bytes() if (run / "evaluation.json").exists() else None
    assert _run(["evaluate", str(run), "--eval-layouts", "held-out", "--episodes", "2", "--no-optimizer",
                 "--random-layouts", "20", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "held-out uniform layouts" in out and "held-out hotspots layouts" in out
    assert "Wall time to deploy: the policy, one episode" in out and "from reset seed 9000000" in out
    doc = read_json(run / "evaluation_held_out.json")["held_out"]
    assert set(doc) == {"uniform", "hotspots"}
    for part in doc.values():
        assert part["summary"]["eval_seed"] == 9_000_000
        assert part["summary"]["metrics"]["normalized_score"]["mean"] is not None
        assert part["summary"]["deploy_wall_s"]["policy_episode"] > 0
    # the run's own evaluation is left as it was
    after = (run / "evaluation.json").read_bytes() if (run / "evaluation.json").exists() else None
    assert after == before
    assert _run(["evaluate", str(run), "--eval-layouts", "held-out", "--episodes", "2", "--no-optimizer",
                 "--random-layouts", "20", "--no-progress", "--json"]) == 0
    assert set(json.loads(capsys.readouterr().out)) == {"uniform", "hotspots"}


def test_evaluate_held_out_of_a_model_without_the_ue_histogram_is_one_line(tmp_path: Path,
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    run = _train(tmp_path, "paper", "--obs-mode", "paper")
    capsys.readouterr()
    assert _run(["evaluate", str(run), "--eval-layouts", "held-out", "--episodes", "1", "--no-optimizer",
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "UE histogram" in err.strip().splitlines()[-1]  # argparse's usage, one line


def test_compare_n_envs_and_held_out_layouts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    hp = tmp_path / "hp.json"
    hp.write_text(json.dumps({"learning_starts": 60, "batch_size": 32}))
    out = tmp_path / "cmp"
    assert _run(["compare", "--algos", "vdn,ddpg", "--seeds", "2", "--timesteps", "120", "--hyperparams", str(hp),
                 "--eval-episodes", "2", "--no-optimizer", "--n-envs", "2", "--eval-layouts", "held-out",
                 "--out", str(out), "--no-progress", *TINY]) == 0
    printed = capsys.readouterr().out
    assert "held-out UE layouts" in printed and "held-out hotspots: normalised score" in printed
    assert "the k-means layout" in printed
    specs = [read_json(p) for p in out.glob("runs/*/*/seed*/spec.json")]
    assert len(specs) == 4 and {s["n_envs"] for s in specs} == {2}
    doc = read_json(out / "compare_held_out.json")
    assert set(doc["normalized_score"]) == {"vdn", "ddpg"}
    for scores in doc["normalized_score"].values():
        assert len(scores["uniform"]) == len(scores["hotspots"]) == 2  # one per seed
    assert doc["deploy_wall_s"]["policy_episode"] > 0 and doc["deploy_wall_s"]["optimized_layout"] is None
    assert len(list(out.glob("runs/*/*/seed*/evaluation_held_out.json"))) == 4
