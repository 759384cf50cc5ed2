"""Tuning studies: workers sharing a storage, resume after a killed worker, PostgreSQL, divergence, errors, export."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from env import AeBSConfig, MultiAeBSJointEnv
from experiments.algorithms import ALGOS, build_model, resolve_preset
from experiments.cli import main as cli_main
from experiments.options import parse_assignments
from experiments.study import TuneSettings, tune
from sb3_hcmix import presets as preset_files
from sb3_hcmix.serialization import to_jsonable
from tuning.export import best_preset, export_best
from tuning.spaces import SEARCH_SPACES, get_space
from tuning.storage import _with_driver, redact, resolve_storage
from tuning.study import finished_trials, is_finished, open_study
from tuning.workers import HOST_ID, fail_stale_trials

REPO = Path(__file__).resolve().parents[1]
TINY = AeBSConfig(n_aebs=3, n_ues=20, max_steps=10)
#: Pinned hyperparameters that make a tiny trial take about a second.
FAST = {"learning_starts": 100, "batch_size": 64, "train_freq": 4, "gradient_steps": 1}
TINY_ARGS = ["--n-aebs", "3", "--n-ues", "20", "--max-steps", "10", "--eval-episodes", "2", "--pruner", "none"]
SHIPPED = ("hcmix", "qmix", "vdn", "ippo", "ddpg")

optuna.logging.set_verbosity(optuna.logging.WARNING)


def tune_main(argv: list[str]) -> int:
    """``sb3-hcmix tune ARGV``."""
    return cli_main(["tune", *argv])


def _set_args(fixed: dict) -> list[str]:
    out: list[str] = []
    for key, value in fixed.items():
        out += ["--set", f"{key}={json.dumps(value)}"]
    return out


def _cli(storage: str, study: str, trials: int, *extra: str, timesteps: int = 200, fixed: dict | None = None) -> list[str]:
    return [
        sys.executable, "-m", "experiments.cli", "tune", "--algo", "vdn", "--max-trials", str(trials), "--storage", storage,
        "--study", study, "--timesteps", str(timesteps), "--eval-freq", "100", *TINY_ARGS,
        *_set_args(FAST if fixed is None else fixed), *extra,
    ]


def _env() -> dict[str, str]:
    return {**os.environ, "SB3_HCMIX_TORCH_THREADS": "1", "PYTHONPATH": str(REPO)}


def _run(cmd: list[str], cwd: Path, timeout: float = 150) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return proc


def _load(storage, study: str, tmp: Path) -> optuna.Study:
    return optuna.load_study(study_name=study, storage=resolve_storage(storage, tmp / "unused.journal"))


# ============================================================================================== workers
def test_two_workers_share_one_journal_study(tmp_path):
    storage = str(tmp_path / "study.journal")
    _run(_cli(storage, "two", 4, "--workers", "2"), tmp_path)
    study = _load(storage, "two", tmp_path)
    # a trial both workers started at the same instant gives its slot up (FAIL, "surplus"): the only other state
    trials = [t for t in study.get_trials() if not t.user_attrs.get("surplus")]
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 4
    assert sorted(t.number for t in trials) == [0, 1, 2, 3]
    assert all(t.state == TrialState.FAIL for t in study.get_trials() if t.user_attrs.get("surplus"))
    assert len({t.user_attrs["pid"] for t in trials}) == 2, "both worker processes must have run trials"
    assert len({json.dumps(t.params, sort_keys=True) for t in trials}) == 4, "workers must sample distinct trials"
    for t in trials:
        assert t.user_attrs["hyperparams"]["learning_starts"] == 100
        assert len(t.user_attrs["seed_values"]) == 2  # two training seeds per trial by default
        assert t.value == pytest.approx(sum(t.user_attrs["seed_values"]) / 2)


def test_killed_worker_resumes_without_losing_or_repeating_trials(tmp_path):
    storage = str(tmp_path / "study.journal")
    slow = {**FAST, "train_freq": 1, "gradient_steps": 1}  # a few seconds per trial: room to kill one mid-trial
    cmd = _cli(storage, "kill", 2, timesteps=400, fixed=slow)
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    victim = None
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if not Path(storage).exists():
                continue
            trials = _load(storage, "kill", tmp_path).get_trials()
            done = [t for t in trials if t.state == TrialState.COMPLETE]
            running = [t for t in trials if t.state == TrialState.RUNNING and "hyperparams" in t.user_attrs]
            if done and running:
                victim = running[0].number
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        if proc.poll() is None and victim is None:
            proc.kill()
        proc.wait(timeout=30)
    assert victim is not None, f"never saw a running trial after a complete one:\n{proc.stderr.read().decode()[-2000:]}"
    before = {t.number: (t.params, t.value) for t in _load(storage, "kill", tmp_path).get_trials()
              if t.state == TrialState.COMPLETE}
    assert len(before) == 1

    _run(cmd, tmp_path)  # the same command resumes the study

    study = _load(storage, "kill", tmp_path)
    trials = {t.number: t for t in study.get_trials()}
    killed = trials[victim]
    assert killed.state == TrialState.FAIL, "the interrupted trial must not count as complete"
    assert killed.user_attrs["interrupted"] is True
    assert "interrupted" in killed.user_attrs["fail_reason"]
    for number, (params, value) in before.items():  # finished trials intact
        assert trials[number].state == TrialState.COMPLETE
        assert (trials[number].params, trials[number].value) == (params, value)
    complete = [t for t in trials.values() if t.state == TrialState.COMPLETE]
    assert len(complete) == 2, "exactly the remainder was run: nothing repeated"
    assert len(finished_trials(study)) == 2
    assert len(trials) == 3  # 2 complete + the interrupted one


def test_two_workers_on_postgresql(tmp_path, postgres_url):
    url = postgres_url
    name = f"test-pg-{uuid.uuid4().hex[:12]}"
    storage = resolve_storage(url, tmp_path / "unused.journal")
    try:
        # two separate commands against one URL: what two machines would run
        cmd = _cli(url, name, 4)
        procs = [subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                 for _ in range(2)]
        for p in procs:
            _, err = p.communicate(timeout=150)
            assert p.returncode == 0, err.decode()[-3000:]
        study = optuna.load_study(study_name=name, storage=storage)
        finished = finished_trials(study)
        assert len(finished) == 4
        assert len({t.number for t in finished}) == 4
        assert all(t.state == TrialState.COMPLETE for t in finished)
        assert len({t.user_attrs["pid"] for t in finished}) == 2, "both workers must have run trials"
    finally:
        try:
            optuna.delete_study(study_name=name, storage=storage)
        except KeyError:
            pass


# ============================================================================================== behaviour
def test_diverging_trial_fails_with_reason_and_study_goes_on(tmp_path):
    settings = TuneSettings(algo="vdn", config=TINY, timesteps=200, eval_freq=100, eval_episodes=2,
                            fixed={**FAST, "learning_starts": 50, "train_freq": 1, "gradient_steps": 1})
    study = open_study(settings, run_dir=tmp_path, study_name="div", pruner="none")
    with pytest.warns(UserWarning, match="out of range"):
        study.enqueue_trial({"learning_rate": 1e6})  # far outside the space: the networks blow up
        study = tune("vdn", TINY, n_trials=2, run_dir=tmp_path, study_name="div", pruner="none",
                          timesteps=200, eval_freq=100, eval_episodes=2, fixed=settings.fixed)
    first, second = study.get_trials()
    assert first.state == TrialState.FAIL
    assert first.user_attrs["diverged"] is True
    assert first.user_attrs["fail_reason"].startswith("diverged: non-finite")
    assert is_finished(first)  # a diverged trial counts: its hyperparameters were tried
    assert second.state == TrialState.COMPLETE and second.value > 0


def _retries(study: optuna.Study) -> list:
    return [t for t in study.get_trials() if t.state == TrialState.WAITING]


def test_trials_of_dead_local_workers_are_failed_and_retried(tmp_path):
    """Journal storage (no trial heartbeat in Optuna): a trial whose worker is a dead process of this machine is
    failed and its hyperparameters queued again; live workers' trials, and other machines' (which a journal cannot
    judge), stay RUNNING."""
    study = optuna.create_study(storage=resolve_storage(None, tmp_path / "s.journal"), study_name="stale")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    cases = {"dead": {"host": HOST_ID, "pid": dead.pid}, "elsewhere": {"host": "elsewhere:1234", "pid": 1},
             "self": {"host": HOST_ID, "pid": os.getpid()}}
    numbers = {}
    for name, attrs in cases.items():
        trial = study.ask({"learning_rate": optuna.distributions.FloatDistribution(1e-5, 1e-2, log=True)})
        for key, value in {**attrs, "hyperparams": {"learning_rate": trial.params["learning_rate"]}}.items():
            trial.set_user_attr(key, value)
        numbers[name] = trial.number
    assert fail_stale_trials(study) == [numbers["dead"]]
    trials = {t.number: t for t in study.get_trials()}
    failed = trials[numbers["dead"]]
    assert failed.state == TrialState.FAIL and failed.user_attrs["interrupted"] is True
    assert "is gone" in failed.user_attrs["fail_reason"] and not is_finished(failed)
    for name in ("elsewhere", "self"):
        assert trials[numbers[name]].state == TrialState.RUNNING
    (retry,) = _retries(study)  # Optuna's retry callback: the same point, without the dead worker's attributes
    assert retry.params == failed.params and retry.system_attrs["failed_trial"] == failed.number
    assert "pid" not in retry.user_attrs and "interrupted" not in retry.user_attrs
    assert retry.user_attrs["hyperparams"] == failed.user_attrs["hyperparams"]
    assert fail_stale_trials(study) == []  # nothing twice


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used with Study.optimize")
def test_silent_workers_fail_by_optunas_rdb_heartbeat_and_are_retried(tmp_path):
    # SQLite's clock has whole seconds: a 1 s grace period and 2.5 s of silence make "stale" certain, and a heartbeat
    # just before the check keeps a trial alive (at most 1 s old)
    storage = resolve_storage(str(tmp_path / "s.db"), tmp_path / "unused.journal", heartbeat_interval=1,
                              grace_period=1)
    study = optuna.create_study(storage=storage, study_name="hb")
    silent = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})
    storage.record_heartbeat(silent._trial_id)  # what Optuna's heartbeat thread does while a worker lives
    alive = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})
    time.sleep(2.5)
    storage.record_heartbeat(alive._trial_id)
    assert fail_stale_trials(study) == [silent.number]
    states = {t.number: t.state for t in study.get_trials()}
    assert states[silent.number] == TrialState.FAIL and states[alive.number] == TrialState.RUNNING
    (retry,) = _retries(study)
    assert retry.params == silent.params and retry.system_attrs["failed_trial"] == silent.number


def test_resume_with_other_settings_is_refused(tmp_path):
    tune("vdn", TINY, n_trials=1, run_dir=tmp_path, study_name="s", pruner="none", timesteps=100,
              eval_freq=0, eval_episodes=1, fixed=FAST)
    with pytest.raises(ValueError, match="different settings.*timesteps"):
        tune("vdn", TINY, n_trials=2, run_dir=tmp_path, study_name="s", pruner="none", timesteps=200,
                  eval_freq=0, eval_episodes=1, fixed=FAST)


def test_config_fields_added_later_leave_the_names_of_earlier_studies_alone():
    """The default name of a study of TINY is the one the version before ``reward_baseline`` gave it (fbb9ee8~1):
    a field added to AeBSConfig since must be in LATE_CONFIG_FIELDS, or every stored study's name changes."""
    from experiments.study import LATE_CONFIG_FIELDS, default_study_name

    assert default_study_name("vdn", TINY) == "vdn-n_aebs3-n_ues20-max_steps10-2ec2eb04"
    defaults = AeBSConfig().to_dict()
    assert all(defaults[k] == v for k, v in LATE_CONFIG_FIELDS.items())


def test_a_study_stored_before_a_config_field_existed_resumes(tmp_path):
    """A study whose stored config lacks a field added since (site_hint, at its default) resumes; the field set to
    another value is a difference, and the refusal names the raw setting when the readable forms agree."""
    from experiments.study import default_study_name

    settings = TuneSettings(algo="vdn", config=TINY, timesteps=100)
    assert "site_hint" not in settings.to_dict()["config"]  # stored as before the field existed
    hinted = TuneSettings(algo="vdn", config=TINY.replace(site_hint="kmeans_snapped"), timesteps=100)
    assert hinted.to_dict()["config"]["site_hint"] == "kmeans_snapped"
    assert default_study_name("vdn", TINY) != default_study_name("vdn", TINY.replace(site_hint="kmeans_snapped"))
    kwargs = dict(run_dir=tmp_path, study_name="s", pruner="none", timesteps=100, eval_freq=0, eval_episodes=1,
                  fixed=FAST)
    tune("vdn", TINY, n_trials=1, **kwargs)
    study = optuna.load_study(study_name="s", storage=resolve_storage(None, tmp_path / "s" / "study.journal"))
    assert "site_hint" not in study.user_attrs["settings"]["config"]
    assert len(tune("vdn", TINY, n_trials=2, **kwargs).trials) == 2  # resumed, not refused
    with pytest.raises(ValueError, match="different settings.*site_hint"):
        tune("vdn", TINY.replace(site_hint="kmeans_snapped"), n_trials=3, **kwargs)


# ============================================================================================== errors
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--algo", "nope", "--max-trials", "2"], "invalid choice: 'nope'"),
        (["--algo", "vdn", "--max-trials", "0"], "must be an integer >= 1"),
        (["--algo", "vdn", "--max-trials", "2", "--space", "nope"], "invalid choice: 'nope'"),
    ],
)
def test_cli_rejects_bad_arguments(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        tune_main([*argv, "--run-dir", str(tmp_path)])
    assert info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--storage", "redis://localhost/0"], "storage URL scheme must be one of"),
        (["--storage", "study.txt"], "path ending in .db/.sqlite"),
        (["--storage", "postgresql://nobody@127.0.0.1:1/none"], "cannot open storage"),
        (["--space", "hcmix"], "search space 'hcmix' applies to ['hcmix'], not to algo 'vdn'"),
        (["--set", "learning_rate=fast"], "learning_rate must be a finite number"),
        (["--set", "noequals"], "expected KEY=VALUE"),
        (["--env-set", "n_aebs=0"], "n_aebs must be >= 1"),
    ],
)
def test_cli_reports_invalid_values_clearly(extra, message, capsys, tmp_path):
    code = tune_main(["--algo", "vdn", "--max-trials", "2", "--run-dir", str(tmp_path), *extra])
    assert code == 2
    assert message in capsys.readouterr().err


def test_python_api_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="algo must be one of"):
        tune("nope", TINY, n_trials=1, run_dir=tmp_path)
    with pytest.raises(ValueError, match="n_trials must be an int >= 1"):
        tune("vdn", TINY, n_trials=0, run_dir=tmp_path)
    with pytest.raises(ValueError, match="workers must be an int >= 1"):
        tune("vdn", TINY, n_trials=1, workers=0, run_dir=tmp_path)
    with pytest.raises(ValueError, match="search space must be one of"):
        tune("vdn", TINY, n_trials=1, space="bogus", run_dir=tmp_path)
    with pytest.raises(ValueError, match="n_seeds must be an int >= 1"):
        tune("vdn", TINY, n_trials=1, n_seeds=0, run_dir=tmp_path)
    with pytest.raises(ValueError, match="storage URL scheme"):
        tune("vdn", TINY, n_trials=1, storage="ftp://x", run_dir=tmp_path)
    assert not any(tmp_path.iterdir()), "invalid arguments must not create anything"


def test_storage_urls():
    assert _with_driver("postgresql://u@h/db").startswith("postgresql+psycopg")  # psycopg 3, the [postgres] extra
    assert _with_driver("postgres://u@h/db").startswith("postgresql+")
    assert _with_driver("postgresql+psycopg2://u@h/db") == "postgresql+psycopg2://u@h/db"
    assert redact("postgresql://user:secret@host/db") == "postgresql://user:***@host/db"
    assert parse_assignments(["a=1", "b=[64, 64]", "c=auto", "d=true"]) == {"a": 1, "b": [64, 64], "c": "auto", "d": True}


# ============================================================================================== spaces, export
@pytest.mark.parametrize("algo", ALGOS)
def test_every_search_space_builds_a_model(algo):
    space = get_space(algo)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(3):
        trial = study.ask()
        hp = space.sample(trial)
        assert json.loads(json.dumps(hp)) == hp, "a hyperparameter set must survive JSON"
        model = build_model(algo, TINY, hp, seed=0)
        assert model.learning_rate == hp["learning_rate"]
        study.tell(trial, 0.0)
    assert set(SEARCH_SPACES) >= set(ALGOS)


def test_copies_space_samples_updates_per_round_beyond_train_freq():
    """The many-copies space keeps train_freq at the default 1 and samples gradient_steps up to 8 updates per round."""
    space = get_space("hcmix", "copies")
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    sampled = []
    for _ in range(12):
        trial = study.ask()
        hp = space.sample(trial, base=preset_files.get_preset("default"))
        assert hp["train_freq"] == 1 and 1 <= hp["gradient_steps"] <= 8
        assert hp["max_grad_norm"] in (0.25, 0.5, 1.0, 2.0) and 5e-4 <= hp["tau"] <= 1e-2
        assert trial.params["train_freq"] == 1  # recorded, so best_params is the whole scalar set
        sampled.append(hp["gradient_steps"])
        study.tell(trial, 0.0)
    assert max(sampled) > 1
    build_model("hcmix", TINY, hp, seed=0, n_envs=2)
    with pytest.raises(ValueError, match="applies to"):
        get_space("iddpg", "copies")


@pytest.mark.parametrize("algo", ["iddpg", "isac"])
def test_shared_copies_spaces_sample_many_updates_per_vector_step_and_build(algo):
    """IDDPG's and ISAC's many-copies spaces keep train_freq at 1 and sample up to 16 updates per vector step (the
    off-policy spaces stop at one), without a gradient-norm clip (SB3's DDPG and SAC have none)."""
    from experiments.algorithms import to_sb3_units

    space = get_space(algo, f"{algo}-copies")
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    sampled = []
    for _ in range(12):
        trial = study.ask()
        hp = space.sample(trial, base=resolve_preset(algo))
        assert hp["train_freq"] == 1 and 1 <= hp["gradient_steps"] <= 16 and "max_grad_norm" not in hp
        assert ("action_noise_sigma" in hp) == (algo == "iddpg") and ("ent_coef" in hp) == (algo == "isac")
        sampled.append(hp["gradient_steps"])
        study.tell(trial, 0.0)
    assert max(sampled) > 8
    model = build_model(algo, TINY, to_sb3_units(algo, TINY, 100, hp)[1], seed=0, n_envs=2)
    assert model.gradient_steps == hp["gradient_steps"]
    with pytest.raises(ValueError, match="applies to"):
        get_space("hcmix", f"{algo}-copies")


def test_export_best_writes_a_preset_build_model_accepts(tmp_path, capsys):
    study = tune("vdn", TINY, n_trials=2, run_dir=tmp_path, study_name="exp", pruner="none",
                      timesteps=100, eval_freq=0, eval_episodes=1, fixed=FAST)
    out = export_best(study, tmp_path / "vdn.json")
    doc = json.loads(out.read_text())
    assert set(doc) >= {"algo", "config", "hyperparams", "value", "study", "n_trials", "date"}
    assert doc["algo"] == "vdn" and doc["study"] == "exp" and doc["n_trials"] == 2
    assert doc["value"] == max(t.value for t in study.get_trials())
    assert AeBSConfig.from_dict(doc["config"]) == TINY
    hp = preset_files.load_preset_file(out, algo="vdn")
    assert hp == doc["hyperparams"]
    build_model("vdn", TINY, hp, seed=1)
    with pytest.raises(ValueError, match="preset for 'vdn', not for 'ddpg'"):
        preset_files.load_preset_file(out, algo="ddpg")

    # the CLI exports an existing study without running trials
    code = tune_main(["--algo", "vdn", "--study", "exp", "--run-dir", str(tmp_path), "--timesteps", "100",
                      "--eval-freq", "0", "--eval-episodes", "1", "--pruner", "none", "--n-aebs", "3", "--n-ues",
                      "20", "--max-steps", "10", *_set_args(FAST), "--export-best", "--out", str(tmp_path / "b.json")])
    assert code == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "b.json").read_text())["hyperparams"] == hp


def test_export_without_completed_trials_is_an_error(tmp_path):
    settings = TuneSettings(algo="vdn", config=TINY)
    study = open_study(settings, run_dir=tmp_path, study_name="empty")
    with pytest.raises(ValueError, match="no completed trial"):
        best_preset(study)


@pytest.mark.parametrize("algo", SHIPPED)
def test_shipped_tuned_presets_build(algo):
    assert algo in preset_files.available_tuned_presets()
    doc = preset_files.read_preset_file(preset_files.tuned_preset_path(algo))
    # tuned on the default scenario: HCMIX-DDPG, QMIX-DDPG, VDN-DDPG and IPPO in the local mode on 16 copies
    # (docs/TUNING.md), joint DDPG in the paper's observation mode (before the local mode existed)
    local = algo in ("hcmix", "qmix", "vdn", "ippo")
    tuned_on = AeBSConfig() if local else AeBSConfig(obs_mode="paper")
    assert doc["algo"] == algo and AeBSConfig.from_dict(doc["config"]) == tuned_on
    assert doc["budget"].get("n_envs", 1) == (16 if local else 1)
    hp = resolve_preset(algo, "tuned")
    assert hp == doc["hyperparams"]
    build_model(algo, TINY, hp, seed=0)


def test_missing_tuned_preset_lists_the_available_ones(monkeypatch, tmp_path):
    (tmp_path / "qmix.json").write_text(json.dumps({"algo": "qmix", "hyperparams": {"learning_rate": 1e-3}}))
    monkeypatch.setattr(preset_files, "TUNED_DIR", tmp_path)
    with pytest.raises(ValueError, match=r"no tuned preset for 'sac'; tuned presets exist for \['qmix'\]"):
        preset_files.load_tuned_preset("sac")
    assert preset_files.load_tuned_preset("qmix") == {"learning_rate": 1e-3}
    with pytest.raises(FileNotFoundError, match="does not exist"):
        preset_files.load_preset_file(tmp_path / "missing.json")



def test_tuned_config_note_names_the_fields_the_preset_was_not_tuned_on(tmp_path):
    import dataclasses

    local, paper = dataclasses.asdict(AeBSConfig()), dataclasses.asdict(AeBSConfig(obs_mode="paper"))
    # the shipped joint-DDPG preset was tuned in the paper mode: the local mode (the default) is named, the paper not
    note = preset_files.tuned_config_note("tuned", "ddpg", local)
    assert note is not None and "obs_mode='paper' (this run: 'local')" in note
    assert preset_files.tuned_config_note("tuned", "ddpg", paper) is None
    # the HCMIX one in the local mode, on 16 copies: only another number of copies is named
    assert preset_files.tuned_config_note("tuned", "hcmix", local, n_envs=16) is None
    assert "n_envs=16 (this run: 1)" in preset_files.tuned_config_note("tuned", "hcmix", local, n_envs=1)
    assert preset_files.tuned_config_note("default", "hcmix", local) is None  # built in: no configuration recorded
    assert preset_files.tuned_config_note("tuned", "sac", local) is None  # no shipped file: resolve_preset says so
    doc = tmp_path / "mine.json"
    doc.write_text(json.dumps({"algo": "vdn", "config": {**paper, "n_aebs": 4, "n_ues": 30}, "hyperparams": {}}))
    note = preset_files.tuned_config_note(str(doc), "vdn", local)
    assert "n_aebs=4 (this run: 10)" in note and "n_ues=30 (this run: 100)" in note and "obs_mode" in note
    # gradient_steps count updates per step of all copies: another number of copies is named too
    doc.write_text(json.dumps({"algo": "vdn", "config": local, "hyperparams": {}, "budget": {"n_envs": 16}}))
    assert preset_files.tuned_config_note(str(doc), "vdn", local) is None  # the run's copies not given
    assert preset_files.tuned_config_note(str(doc), "vdn", local, n_envs=16) is None
    assert "n_envs=16 (this run: 4)" in preset_files.tuned_config_note(str(doc), "vdn", local, n_envs=4)
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"learning_rate": 1e-3}))  # a bare preset records no configuration
    assert preset_files.tuned_config_note(str(bare), "vdn", local) is None

def test_iddpg_trial_gets_the_experiments_env_step_budget():
    """IDDPG counts agent slots: a trial converts budget, learning_starts and buffer_size like the experiments do."""
    from experiments.study import train_and_evaluate

    hp = {**resolve_preset("iddpg"), "learning_starts": 40, "buffer_size": 1_000, "batch_size": 16}
    settings = TuneSettings(algo="iddpg", config=TINY, timesteps=60, eval_freq=0, eval_episodes=1)
    _, callback = train_and_evaluate(settings, hp, seed=0)
    model = callback.model
    assert model.num_timesteps == 60 * TINY.n_aebs
    assert model.learning_starts == 40 * TINY.n_aebs
    assert model.replay_buffer.buffer_size * model.n_envs == 1_000 * TINY.n_aebs
    assert hp["learning_starts"] == 40  # the caller's (env-step) hyperparameters are untouched


def test_export_best_never_overwrites_a_file_it_did_not_write(tmp_path):
    study = tune("vdn", TINY, n_trials=1, run_dir=tmp_path, study_name="keep", pruner="none",
                      timesteps=100, eval_freq=0, eval_episodes=1, fixed=FAST)
    mine = tmp_path / "notes.json"
    mine.write_text('{"my": "notes"}')
    with pytest.raises(FileExistsError, match="left untouched"):
        export_best(study, mine)
    assert mine.read_text() == '{"my": "notes"}'
    out = export_best(study, tmp_path / "best.json")
    assert export_best(study, out) == out  # its own preset is replaced


def test_export_and_report_read_a_study_with_its_own_settings(tmp_path, capsys):
    """--export-best / --report only read: a study made with other budget options is exported without repeating
    them; another algorithm is still refused."""
    tune("vdn", TINY, n_trials=1, run_dir=tmp_path, study_name="mine", pruner="none",
              timesteps=100, eval_freq=0, eval_episodes=1, fixed=FAST)
    base = ["--study", "mine", "--run-dir", str(tmp_path), "--n-aebs", str(TINY.n_aebs), "--n-ues", str(TINY.n_ues),
            "--max-steps", str(TINY.max_steps)]
    out = tmp_path / "best.json"
    assert tune_main(["--algo", "vdn", *base, "--export-best", "--out", str(out)]) == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["budget"]["timesteps"] == 100  # the study's own, not the default 3000
    assert tune_main(["--algo", "qmix", *base, "--export-best", "--out", str(tmp_path / "q.json")]) == 2
    assert "different settings" in capsys.readouterr().err and not (tmp_path / "q.json").exists()


def test_export_best_of_a_missing_study_leaves_no_journal(tmp_path, capsys):
    code = tune_main(["--algo", "vdn", "--study", "nothing", "--run-dir", str(tmp_path), "--export-best"])
    assert code == 2 and "no study 'nothing'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["thesis.journal", "notes.db"])
def test_storage_file_that_is_not_ours_is_refused_untouched(tmp_path, name):
    path = tmp_path / name
    path.write_text("my thesis\n")
    with pytest.raises(ValueError, match="left untouched"):
        resolve_storage(str(path), tmp_path / "unused.journal")
    assert path.read_text() == "my thesis\n"


@pytest.mark.parametrize(("url", "secret"), [
    ("postgresql://h/db?user=u&password=X9secret", "X9secret"),
    ("postgresql://u:S3/cr3t@h/db", "cr3t"),
    ("postgresql://u:p@ss@h/db", "ss@"),
    ("postgresql://u:pw9secret@h/db?sslpassword=Y9secret", "9secret"),
])
def test_redact_hides_every_password_form(url, secret):
    shown = redact(url)
    assert secret not in shown and "***" in shown and shown.startswith("postgresql://")
    assert "@h/db" in shown or "//h/db" in shown  # the rest stays readable


def test_storage_errors_never_quote_the_password():
    # port 1 on loopback: refused at once; the driver's message must not carry the password out
    with pytest.raises(ValueError) as exc:
        resolve_storage("postgresql://u:S3/cr3t@127.0.0.1:1/db?connect_timeout=2", "unused.journal")
    assert "cr3t" not in str(exc.value) and "cannot open storage" in str(exc.value)
    assert exc.value.__cause__ is None and exc.value.__suppress_context__


def test_password_from_the_environment(monkeypatch, capsys):
    from tuning.storage import parse_url, with_password_from_env

    monkeypatch.setenv("SB3_TEST_DB_PASSWORD", "a/b@c")
    url = with_password_from_env("postgresql://u@h/db", "SB3_TEST_DB_PASSWORD")
    assert parse_url(url).password == "a/b@c" and "a/b@c" not in redact(url)
    with pytest.raises(ValueError, match="already holds a password"):
        with_password_from_env("postgresql://u:x@h/db", "SB3_TEST_DB_PASSWORD")
    monkeypatch.delenv("SB3_TEST_DB_PASSWORD")
    assert tune_main(["--algo", "vdn", "--max-trials", "1", "--storage", "postgresql://u@h/db",
                      "--storage-env", "SB3_TEST_DB_PASSWORD"]) == 2
    assert "SB3_TEST_DB_PASSWORD is not set" in capsys.readouterr().err


def test_bad_pinned_hyperparameter_fails_before_the_study_stores_settings(tmp_path, capsys):
    args = ["--algo", "vdn", "--max-trials", "1", "--run-dir", str(tmp_path), "--study", "fix", "--timesteps", "100",
            "--eval-freq", "0", "--eval-episodes", "1", "--pruner", "none", "--n-aebs", "3", "--n-ues", "20",
            "--max-steps", "10", *_set_args(FAST)]
    assert tune_main([*args, "--set", "bogus=1"]) == 2
    err = capsys.readouterr().err
    assert "bogus=1" in err and "Traceback" not in err
    assert not (tmp_path / "fix").exists()
    assert tune_main(args) == 0, capsys.readouterr().err  # the corrected command is not "different settings"


def test_study_without_finished_trials_takes_the_new_settings(tmp_path):
    first = TuneSettings(algo="vdn", config=TINY, timesteps=100)
    study = open_study(first, run_dir=tmp_path, study_name="t")
    study.tell(study.ask(), state=TrialState.FAIL)  # e.g. a first trial that failed on a bad value
    second = TuneSettings(algo="vdn", config=TINY, timesteps=200)
    assert open_study(second, run_dir=tmp_path, study_name="t").user_attrs["settings"]["timesteps"] == 200


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_tune_timeout_must_be_finite_and_positive(value, capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        tune_main(["--algo", "vdn", "--max-trials", "1", "--run-dir", str(tmp_path), "--timeout", value])
    assert info.value.code == 2 and "--timeout" in capsys.readouterr().err
    with pytest.raises(ValueError, match="timeout"):
        tune("vdn", TINY, n_trials=1, run_dir=tmp_path, timeout=float(value))


# ============================================================================================== issue 13
#: A trial of a fraction of a second: no gradient step (learning_starts > timesteps), one seed, one episode.
QUICK = ["--algo", "vdn", "--timesteps", "40", "--eval-freq", "20", "--eval-episodes", "1", "--seeds", "1",
         "--n-aebs", "3", "--n-ues", "20", "--max-steps", "10", "--no-progress"]


def test_same_sampler_seed_one_worker_proposes_the_same_trials(tmp_path, capsys):
    def params(run_dir, seed):
        assert tune_main([*QUICK, "--n-trials", "3", "--run-dir", str(run_dir), "--sampler-seed", str(seed)]) == 0
        study = optuna.load_study(study_name=capsys_study(capsys), storage=resolve_storage(
            None, next(Path(run_dir).glob("*/study.journal"))))
        return [t.params for t in sorted(study.get_trials(), key=lambda t: t.number)]

    first, again, other = params(tmp_path / "a", 0), params(tmp_path / "b", 0), params(tmp_path / "c", 1)
    assert len(first) == 3 and first == again  # same seed, one worker: the same trials, in the same order
    assert first[0] != other[0]


def capsys_study(capsys) -> str:
    """The study name from the JSON summary ``tune`` prints."""
    out = capsys.readouterr().out
    return json.loads(out[out.index("{"): out.rindex("}") + 1])["study"]


def test_n_trials_adds_trials_max_trials_caps_the_total(tmp_path, capsys):
    base = [*QUICK, "--run-dir", str(tmp_path), "--study", "n"]
    assert tune_main([*base, "--n-trials", "2"]) == 0
    capsys.readouterr()
    assert tune_main([*base, "--n-trials", "2"]) == 0  # two more: 4
    assert capsys_study(capsys) == "n"
    study = optuna.load_study(study_name="n", storage=resolve_storage(None, tmp_path / "n" / "study.journal"))
    assert len(finished_trials(study)) == 4
    assert tune_main([*base, "--n-trials", "5", "--max-trials", "5"]) == 0  # the total wins: one more
    assert tune_main([*base, "--max-trials", "5"]) == 0  # the total is reached: nothing left to do
    study = optuna.load_study(study_name="n", storage=resolve_storage(None, tmp_path / "n" / "study.journal"))
    assert len(finished_trials(study)) == 5
    assert tune_main([*QUICK, "--run-dir", str(tmp_path)]) == 2
    assert "--max-trials N or --n-trials N is required" in capsys.readouterr().err


def test_readable_study_attributes_and_best_params_are_constructor_keywords(tmp_path):
    """``VDNDDPG("MlpPolicy", env, **study.best_params)`` builds the tuned model (issue 13), from a real study."""
    from stable_baselines3.common.env_util import make_vec_env

    from experiments.study import default_study_name
    from sb3_hcmix.hcmix import VDNDDPG
    from tuning.export import best_constructor_kwargs

    study = tune("vdn", TINY, n_trials=2, run_dir=tmp_path, pruner="none", timesteps=100, eval_freq=0,
                      eval_episodes=1, n_seeds=1, fixed=FAST)
    assert study.study_name == default_study_name("vdn", TINY) == "vdn-n_aebs3-n_ues20-max_steps10-" \
        + study.study_name.rsplit("-", 1)[1]
    assert study.metric_names == ["deployment_ee_mbit_per_j"]
    attrs = study.user_attrs
    assert attrs["algo"] == "vdn" and attrs["timesteps"] == 100 and attrs["space"] == "vdn"
    assert attrs["config_changes"] == {"n_aebs": 3, "n_ues": 20, "max_steps": 10}
    assert attrs["fixed"]["gradient_steps"] == 1 and "settings" in attrs  # the object resumption compares
    best = study.best_trial
    # derived quantities are user attributes, not parameters
    assert best.user_attrs["utd_ratio"] == 0.25 and best.user_attrs["net_arch"] == [64, 64]
    assert not {"net_width", "utd_ratio", "noise_std"} & set(study.best_params)
    # the pinned and the base preset's scalars are parameters too: best_params is the whole scalar set
    assert {"learning_rate", "tau", "action_noise_sigma", "epsilon", "buffer_size", "max_grad_norm"} <= set(
        study.best_params)
    assert study.best_params["learning_starts"] == 100 and study.best_params["gradient_steps"] == 1
    env = make_vec_env(MultiAeBSJointEnv, n_envs=1, seed=0, env_kwargs={"config": TINY})
    direct = VDNDDPG("MlpPolicy", env, seed=0, device="cpu", **study.best_params)
    tuned = build_model("vdn", TINY, best.user_attrs["hyperparams"], seed=0, device="cpu")  # what the trial trained
    for attr in ("learning_rate", "tau", "gamma", "batch_size", "buffer_size", "learning_starts", "epsilon",
                 "action_noise_sigma", "max_grad_norm", "gradient_steps"):
        assert getattr(direct, attr) == getattr(tuned, attr), attr
    assert direct.train_freq == tuned.train_freq
    # the trial's net_arch is the policy's own default, which VDNDDPG does not write into policy_kwargs
    assert direct.policy.actor.net_arch == tuned.policy.actor.net_arch == [64, 64]
    assert {k: v for k, v in tuned.policy_kwargs.items() if k != "net_arch"} == direct.policy_kwargs
    for a, b in zip(direct.policy.parameters(), tuned.policy.parameters(), strict=True):
        assert bool((a == b).all())  # same seed, same networks: the same model
    # the whole preset (policy_kwargs too) for studies that pin what a parameter cannot hold
    assert best_constructor_kwargs(study) == best.user_attrs["hyperparams"]


def test_a_shipped_study_of_an_earlier_version_exports_as_constructor_keywords(tmp_path):
    """docs/results/ ships studies whose trials hold the earlier spellings (``net_arch`` at the top level,
    ``noise_std``): their best trial still exports as constructor keywords (they stay readable)."""
    study = tune("vdn", TINY, n_trials=1, run_dir=tmp_path, study_name="old", pruner="none", timesteps=100,
                      eval_freq=0, eval_episodes=1, n_seeds=1, fixed=FAST)
    # a finished trial as an earlier version recorded it
    old_hp = {"buffer_size": 100000, "learning_rate": 1e-3, "tau": 0.01, "gamma": 0.99, "batch_size": 64,
              "learning_starts": 100, "train_freq": 4, "gradient_steps": 1, "net_arch": [64, 64], "noise_std": 0.2,
              "epsilon": 0.0}
    study.add_trial(optuna.trial.create_trial(
        params={"learning_rate": 1e-3, "tau": 0.01, "gamma": 0.99, "noise_std": 0.2, "epsilon": 0.0},
        distributions={"learning_rate": optuna.distributions.FloatDistribution(1e-5, 1e-2, log=True),
                       "tau": optuna.distributions.FloatDistribution(1e-3, 0.5, log=True),
                       "gamma": optuna.distributions.CategoricalDistribution([0.9, 0.95, 0.98, 0.99]),
                       "noise_std": optuna.distributions.FloatDistribution(0.02, 0.5, log=True),
                       "epsilon": optuna.distributions.CategoricalDistribution([0.0, 0.05, 0.1, 0.2])},
        value=1e6, user_attrs={"hyperparams": old_hp}))
    doc = best_preset(study)
    assert doc["trial"] == 1 and doc["hyperparams"]["action_noise_sigma"] == 0.2
    assert doc["hyperparams"]["policy_kwargs"] == {"net_arch": [64, 64]} and "noise_std" not in doc["hyperparams"]
    from tuning.study import study_summary

    assert study_summary(study)["best_hyperparams"] == doc["hyperparams"]  # what tune --report prints
    build_model("vdn", TINY, doc["hyperparams"], seed=0)


def test_samplers_and_pruners(tmp_path, capsys):
    from tuning.study import make_pruner, make_sampler

    settings = TuneSettings(algo="vdn", config=TINY, timesteps=100, eval_freq=20, n_seeds=2)
    assert isinstance(make_sampler("random", 0), optuna.samplers.RandomSampler)
    assert isinstance(make_sampler("auto", 0), optuna.samplers.TPESampler)
    assert make_sampler("tpe", 0, n_startup_trials=7)._n_startup_trials == 7
    assert isinstance(make_pruner("halving", settings.max_resource()), optuna.pruners.SuccessiveHalvingPruner)
    hyperband = make_pruner("hyperband", settings.max_resource())
    assert isinstance(hyperband, optuna.pruners.HyperbandPruner) and hyperband._max_resource == 10
    assert make_pruner("median", settings.max_resource(), n_startup_trials=3)._n_startup_trials == 3
    assert tune_main([*QUICK, "--n-trials", "2", "--run-dir", str(tmp_path), "--sampler", "random", "--pruner",
                      "hyperband", "--study", "r"]) == 0
    study = optuna.load_study(study_name="r", storage=resolve_storage(None, tmp_path / "r" / "study.journal"))
    assert len(finished_trials(study)) == 2
    try:
        import cmaes  # noqa: F401
    except ImportError:
        assert tune_main([*QUICK, "--n-trials", "1", "--run-dir", str(tmp_path), "--sampler", "cmaes"]) == 2
        err = capsys.readouterr().err
        assert "needs the cmaes package" in err and "Traceback" not in err
        assert not any(p.name.startswith("vdn-") for p in tmp_path.iterdir())
    with pytest.raises(SystemExit):
        tune_main([*QUICK, "--n-trials", "1", "--run-dir", str(tmp_path), "--pruner", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err


def test_report_writes_csv_and_plots_and_never_overwrites_foreign_files(tmp_path, capsys):
    import csv

    base = [*QUICK, "--run-dir", str(tmp_path), "--study", "rep"]
    assert tune_main([*base, "--n-trials", "3", "--report"]) == 0
    out = capsys.readouterr().out
    report = tmp_path / "rep" / "report"
    for name in ("trials.csv", "optimization_history.png", "param_importances.png", "parallel_coordinate.png"):
        assert (report / name).is_file() and (report / name).stat().st_size > 0, name
    assert "best trial" in out
    rows = list(csv.DictReader((report / "trials.csv").open()))
    assert len(rows) == 3 and {"number", "value", "state", "params_learning_rate", "user_attrs_seed_values"} <= set(rows[0])
    assert {r["state"] for r in rows} <= {"COMPLETE", "PRUNED"}
    # alone, for an existing study, into a directory of the user's: refused, the user's file untouched
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert tune_main([*base, "--report", "--report-dir", str(mine)]) == 2
    assert "left untouched" in capsys.readouterr().err and (mine / "notes.txt").read_text() == "keep"
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_tune_progress_bar_shows_trials_and_the_best_value(tmp_path, capsys):
    assert tune_main([*QUICK, "--n-trials", "2", "--run-dir", str(tmp_path), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "2/2" in err and "trial" in err and "best " in err and "best deployment_ee_mbit_per_j " in err
    assert tune_main([*QUICK, "--n-trials", "1", "--run-dir", str(tmp_path)]) == 0  # --no-progress: no bar
    assert "trial/s" not in capsys.readouterr().err and "1/1" not in capsys.readouterr().err


def test_tune_warns_when_trials_cannot_learn_and_takes_n_evaluations(tmp_path, capsys):
    base = [*QUICK, "--run-dir", str(tmp_path), "--n-trials", "1"]
    assert tune_main([*base, "--study", "w"]) == 0  # 40 steps, the space samples learning_starts up to 1000
    assert "--timesteps 40 <= learning_starts 1000" in capsys.readouterr().err
    assert tune_main([*base, "--study", "p", "--params", "learning_starts=20"]) == 0
    assert "warning" not in capsys.readouterr().err
    i = base.index("--eval-freq")
    quick = base[:i] + base[i + 2:]
    assert tune_main([*quick, "--study", "e", "--n-evaluations", "4"]) == 0
    study = optuna.load_study(study_name="e", storage=resolve_storage(None, tmp_path / "e" / "study.journal"))
    assert study.user_attrs["eval_freq"] == 10
    assert tune_main([*base, "--study", "x", "--n-evaluations", "4"]) == 2
    assert "--eval-freq and --n-evaluations" in capsys.readouterr().err


def test_n_new_trials_is_shared_by_the_workers_of_one_call(tmp_path):
    """--n-trials 3 --workers 2: the two processes run 3 trials together, not 3 each."""
    study = tune("vdn", TINY, n_new_trials=3, workers=2, run_dir=tmp_path, study_name="shared", pruner="none",
                      timesteps=40, eval_freq=0, eval_episodes=1, n_seeds=1, fixed=FAST, sampler_seed=0)
    trials = study.get_trials()
    assert len(trials) == 3 and all(t.state == TrialState.COMPLETE for t in trials)
    assert len({json.dumps(t.params, sort_keys=True) for t in trials}) == 3  # the workers' streams differ


# ============================================================================================== held-out layouts
def test_held_out_eval_layouts_are_the_objective_and_keep_old_studies_resumable(tmp_path):
    from env.evaluation import HELD_OUT_SEED, evaluate_deployment_policy, held_out_config
    from experiments.study import deployment_objective, train_and_evaluate

    default = TuneSettings(algo="vdn", config=TINY, timesteps=100)
    assert "eval_layouts" not in default.to_dict()  # a study stored before the option resumes unchanged
    held = TuneSettings(algo="vdn", config=TINY, timesteps=120, eval_freq=0, eval_episodes=2,
                        fixed={**FAST, "learning_starts": 40}, eval_layouts="held-out", n_envs=2)
    assert TuneSettings.from_dict(held.to_dict()) == held
    with pytest.raises(ValueError, match=r"eval_layouts must be one of \['training', 'held-out'\], got 'test'"):
        TuneSettings(algo="vdn", config=TINY, eval_layouts="test")
    with pytest.raises(ValueError, match="UE histogram"):
        TuneSettings(algo="vdn", config=TINY.replace(obs_mode="paper"), eval_layouts="held-out")
    value, callback = train_and_evaluate(held, resolve_preset("vdn") | held.fixed, seed=0)
    # the objective is the mean over the held-out episodes of both distributions
    expected = [evaluate_deployment_policy(callback.model, held_out_config(TINY, d), n_episodes=2,
                                           seed=HELD_OUT_SEED).deployment_ee_mbit_per_j.mean()
                for d in ("uniform", "hotspots")]
    assert value == pytest.approx(sum(expected) / 2, rel=1e-12)
    assert value != pytest.approx(deployment_objective(callback.model, TINY, 2)[0], rel=1e-9)


# ============================================================================================== the generic tuner
def test_the_generic_tuner_tunes_a_learner_on_mpe2(tmp_path):
    """``tuning.generic.optimize`` on an env nobody here wrote: 2 trials of VDN-DDPG on simple_spread_v4, the
    docstring's recipe with a tiny budget; a journal file keeps the study, and a second call resumes it."""
    simple_spread_v4 = pytest.importorskip("mpe2.simple_spread_v4", reason="mpe2 is a test extra (Python >= 3.11)")
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_hcmix import VDNDDPG, get_preset
    from sb3_hcmix.wrappers import ParallelJointEnv
    from tuning.generic import optimize
    from tuning.spaces import SEARCH_SPACES

    def make_env():
        return ParallelJointEnv(simple_spread_v4.parallel_env(N=2, max_cycles=5, continuous_actions=True))

    built: list[dict] = []

    def make_model(hp, seed):
        built.append(hp)
        return VDNDDPG("MlpPolicy", make_env(), seed=seed, device="cpu", **hp)

    def evaluate(model):
        return evaluate_policy(model, make_env(), n_eval_episodes=2)[0]

    fixed = {"learning_starts": 40, "batch_size": 16, "buffer_size": 500, "train_freq": 4}
    journal = tmp_path / "mpe.journal"
    study = optimize(make_model, evaluate, SEARCH_SPACES["vdn"], base=get_preset("mpe"), fixed=fixed,
                     timesteps=100, eval_freq=50, n_trials=2, storage=journal, sampler_seed=0, pruner="none")
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    for trial, hp in zip(study.trials, built, strict=True):
        assert trial.user_attrs["hyperparams"] == to_jsonable(hp)
        assert hp["policy_kwargs"]["n_critics"] == 2 and hp["learning_starts"] == 40  # base, then the pins
        assert 1e-5 <= hp["learning_rate"] <= 1e-2 and hp["gradient_steps"] <= hp["train_freq"]
        assert [step for step, _ in trial.user_attrs["evaluations"][0]] == [50, 100]  # eval_freq apart, then final
        assert trial.value == trial.user_attrs["seed_values"][0] == trial.user_attrs["evaluations"][0][-1][1]
    resumed = optimize(make_model, evaluate, SEARCH_SPACES["vdn"], base=get_preset("mpe"), fixed=fixed,
                       timesteps=100, n_trials=1, storage=journal, pruner="none")
    assert len(resumed.trials) == 3
    VDNDDPG("MlpPolicy", make_env(), **study.best_trial.user_attrs["hyperparams"])  # the best set builds the model


def test_the_generic_tuner_fails_a_diverged_trial_and_goes_on_and_checks_its_arguments():
    from sb3_hcmix import VDNDDPG
    from tuning.generic import optimize
    from tuning.spaces import Param

    def make_model(hp, seed):
        return VDNDDPG("MlpPolicy", MultiAeBSJointEnv(TINY), seed=seed, device="cpu", **hp)

    space = [Param("learning_rate", "float", 1e-4, 1e-3, log=True)]
    study = optimize(make_model, lambda model: float("nan"), space, fixed=FAST, timesteps=50, n_trials=2)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.FAIL] * 2
    assert all(t.user_attrs["diverged"] and "non-finite objective" in t.user_attrs["fail_reason"]
               for t in study.trials)
    with pytest.raises(ValueError, match="timesteps must be an int >= 1, got 0"):
        optimize(make_model, lambda model: 0.0, space, timesteps=0, n_trials=1)
    with pytest.raises(TypeError, match="space must be a SearchSpace or a non-empty sequence of Param"):
        optimize(make_model, lambda model: 0.0, [], timesteps=1, n_trials=1)
    with pytest.raises(ValueError, match="pruner must be one of"):
        optimize(make_model, lambda model: 0.0, space, timesteps=1, n_trials=1, pruner="sometimes")
    with pytest.raises(TypeError, match=r"evaluate\(model\) must return a number or \(number"):
        optimize(make_model, lambda model: (1.0, 0.5), space, fixed=FAST, timesteps=20, n_trials=1)
