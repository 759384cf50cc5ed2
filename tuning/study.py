"""Create and resume tuning studies: names, samplers, pruners, stored settings, counting (running them:
:mod:`tuning.workers`).

Semantics (see ``docs/TUNING.md``):

- ``n_trials`` is the study's *total* target of finished trials, whichever worker or machine ran them: running the
  same command again after an interruption runs only the remainder. Finished = COMPLETE, PRUNED, or FAIL because the
  hyperparameters diverged (``user_attrs["diverged"]``). A trial whose worker died (killed, machine lost) is marked
  FAIL and is *not* finished: its hyperparameters are queued again (a WAITING retry, run first by the next worker).
- Dead workers are Optuna's business where Optuna has a mechanism: on an RDB storage (PostgreSQL, MySQL, SQLite)
  every worker keeps Optuna's heartbeat (``heartbeat_interval``), and the next worker to start a trial fails a RUNNING
  trial silent for ``grace_period`` seconds and queues its hyperparameters again (Optuna's retry callback,
  :func:`tuning.storage.retry_stale_trial`). Optuna's journal storage (the default file) has no trial heartbeat, so
  every worker records ``host`` (hostname + boot id) and ``pid`` on its trial, and a trial whose worker is a dead
  process of this machine is failed (``user_attrs["interrupted"]``) and retried the same way. Several machines
  share a study through a database, not a journal file.
- A worker starts a trial only while finished + running trials are below the target, and a trial that finds itself
  beyond the target (two workers started at the same instant) gives its slot up (FAIL, ``user_attrs["surplus"]``,
  not counted), so the number of finished trials ends exactly at the target.
- ``n_new_trials`` (``--n-trials``) instead or as well: this call starts at most that many trials (its workers
  share one counter).
- ``workers=W`` runs W processes (spawn context, one torch thread each) on the same storage, or W Ray tasks on a
  cluster (``ray_address``); several machines also join by running the same command with the same ``--storage`` URL
  and ``--study`` name.
"""


from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import os
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

import optuna
from optuna.trial import FrozenTrial, TrialState

from sb3_hcmix.presets import normalize_preset
from tuning.objective import Objective
from tuning.storage import describe_storage, resolve_storage

log = logging.getLogger("tuning")

#: Default root of the run directories (``<run_dir>/<study>/study.journal`` is the default storage).
DEFAULT_RUN_DIR = "runs/tune"
#: ``median``: MedianPruner; ``halving``: SuccessiveHalvingPruner; ``hyperband``: HyperbandPruner; ``none``.
PRUNERS = ("median", "halving", "hyperband", "none")
#: ``tpe`` (multivariate, constant liar), ``random``, ``cmaes`` (needs the ``cmaes`` package), ``auto`` (= tpe).
SAMPLERS = ("tpe", "random", "cmaes", "auto")


class StudySettings(Protocol):
    """What a study optimises and with which budget. :func:`open_study` stores :meth:`to_dict` in the study and
    compares it when the study resumes; every worker (a process or a Ray task: the object must pickle) trains with
    :meth:`objective`. ``experiments.study.TuneSettings`` is the AeBS one."""

    #: the objective's name (``study.set_metric_names``; optuna-dashboard shows it)
    metric_name: str
    #: what the study maximises, in words (the study's ``objective`` user attribute)
    objective_description: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form, stored as the study's ``settings`` user attribute."""

    def readable(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """A stored :meth:`to_dict` as the study's readable user attributes (one per setting)."""

    def default_study_name(self) -> str:
        """The study's name when the caller gives none."""

    def max_resource(self) -> int:
        """How many evaluations a trial reports (the pruners' resource)."""

    def check(self) -> None:
        """Raise ``ValueError`` if a sampled set cannot build, before a study stores anything."""

    def objective(self) -> Objective:
        """The trial objective."""



# ============================================================================================== counting
def is_finished(trial: FrozenTrial) -> bool:
    """Counts towards the study's target: COMPLETE, PRUNED, or FAIL by divergence."""
    if trial.state in (TrialState.COMPLETE, TrialState.PRUNED):
        return True
    return trial.state == TrialState.FAIL and bool(trial.user_attrs.get("diverged"))


def finished_trials(study: optuna.Study) -> list[FrozenTrial]:
    return [t for t in study.get_trials(deepcopy=False) if is_finished(t)]


# ============================================================================================== study
def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"study name must be a non-empty string, got {name!r}")
    if any(c in name for c in "/\\") or name in (".", ".."):
        raise ValueError(f"study name must not contain path separators, got {name!r}")
    return name


def make_pruner(pruner: str, max_resource: int, n_startup_trials: int = 5) -> optuna.pruners.BasePruner:
    """The pruner of the periodic evaluations (report steps ``0 .. max_resource - 1``: ``n_seeds * evals_per_seed``)."""
    if pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=1)
    if pruner == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=1, reduction_factor=3)
    if pruner == "hyperband":
        return optuna.pruners.HyperbandPruner(min_resource=1, max_resource=max(1, int(max_resource)),
                                              reduction_factor=3)
    if pruner == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"pruner must be one of {list(PRUNERS)}, got {pruner!r}")


def check_sampler(sampler: str) -> str:
    """Validate a sampler name (``cmaes`` needs the ``cmaes`` package); return it."""
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {list(SAMPLERS)}, got {sampler!r}")
    if sampler == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise ValueError("--sampler cmaes needs the cmaes package (pip install cmaes); or use --sampler tpe") \
                from None
    return sampler


def worker_seed(sampler_seed: int, worker_index: int = 0, n_existing_trials: int = 0) -> int:
    """The sampler seed of one worker: a function of the seed, the worker's index and the study's trial count.

    One worker on a new study therefore proposes the same trials for the same ``sampler_seed`` (reproducible);
    workers of one command get different streams (no duplicate start-up trials), and a resumed study does not
    replay the random start-up points it already tried.
    """
    import numpy as np

    return int(np.random.SeedSequence([int(sampler_seed), int(worker_index), int(n_existing_trials)])
               .generate_state(1)[0])


def make_sampler(sampler: str = "tpe", sampler_seed: int | None = None, n_startup_trials: int = 5,
                  worker_index: int = 0, n_existing_trials: int = 0) -> optuna.samplers.BaseSampler:
    seed = None if sampler_seed is None else worker_seed(sampler_seed, worker_index, n_existing_trials)
    with warnings.catch_warnings():  # multivariate / constant_liar are "experimental" options
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if sampler == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if check_sampler(sampler) == "cmaes":
            # CMA-ES samples the numeric parameters; categorical ones come from its independent (random) sampler
            return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=n_startup_trials,
                                                warn_independent_sampling=False)
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=n_startup_trials, multivariate=True,
                                          constant_liar=True)


def open_study(
    settings: StudySettings,
    storage: Any = None,
    study_name: str | None = None,
    run_dir: str | os.PathLike[str] = DEFAULT_RUN_DIR,
    pruner: str = "median",
    sampler_seed: int | None = None,
    create: bool = True,
    heartbeat_interval: int = 30,
    grace_period: int = 120,
    sampler: str = "tpe",
    n_startup_trials: int = 5,
    worker_index: int = 0,
) -> optuna.Study:
    """Create or load the study of ``settings``; a loaded study must have been created with the same settings.

    The sampler is seeded by :func:`worker_seed` (``sampler_seed``, ``worker_index``, the trials already in the
    study). A new study gets its objective's name (``set_metric_names``) and its settings as one user attribute per
    setting (``StudySettings.readable``) besides the ``settings`` object resumption compares.

    Raises:
        ValueError: on a settings mismatch, a bad storage argument, or (``create=False``) a missing study.
    """
    name = study_name
    if name is None:
        name = settings.default_study_name()
    name = _check_name(name)
    default_path = Path(run_dir) / name / "study.journal"
    if not create:
        # opening a journal creates the file: an --export-best of a missing study must leave nothing behind
        is_path = storage is None or (isinstance(storage, (str, os.PathLike)) and "://" not in os.fspath(storage))
        journal = default_path if storage is None else Path(os.fspath(storage)) if is_path else None
        if journal is not None and not journal.exists():
            raise ValueError(f"no study {name!r}: {describe_storage(storage, default_path)} does not exist")
    resolved = resolve_storage(storage, default_path, heartbeat_interval=heartbeat_interval, grace_period=grace_period)
    kwargs = dict(study_name=name, storage=resolved, pruner=make_pruner(pruner, settings.max_resource(), n_startup_trials),
                  sampler=make_sampler(sampler, None, n_startup_trials))
    if create:
        study = optuna.create_study(direction="maximize", load_if_exists=True, **kwargs)
    else:
        try:
            study = optuna.load_study(**kwargs)
        except KeyError as exc:
            raise ValueError(f"no study {name!r} in {describe_storage(storage, default_path)}") from exc
    stored = study.user_attrs.get("settings")
    wanted = json.loads(json.dumps(settings.to_dict()))
    live = [t for t in study.get_trials(deepcopy=False) if is_finished(t) or t.state == TrialState.RUNNING]
    # compared as the readable settings: a config field added since the study was stored reads as its default
    differs = stored is not None and settings.readable(stored) != settings.readable(wanted)
    if differs and create and not live:
        # nothing finished or running under the stored settings (e.g. the first trial failed on a bad --set):
        # the corrected command takes the study over instead of being refused as "different settings"
        log.warning("study %r has no finished trial: its settings are replaced by the requested ones", name)
        stored = None
    if stored is None:
        study.set_user_attr("settings", wanted)
        study.set_user_attr("created", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
        _set_readable_attrs(study, settings, wanted)
    elif differs and not create and stored.get("algo") == wanted.get("algo"):
        # only read (--export-best / --report): what the study holds does not depend on the budget options, so
        # its own settings stand instead of requiring the command that created it to be repeated
        log.info("study %r: reading it with its stored settings", name)
    elif differs:
        old, new = settings.readable(stored), settings.readable(wanted)
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        raise ValueError(
            f"study {name!r} was created with different settings ({', '.join(diff)} differ): "
            f"stored {_pick(old, diff)}, requested {_pick(new, diff)}; "
            "use the original options to resume it, or another --study name"
        )
    # the sampler is seeded now that the study's trial count is known (see worker_seed)
    study.sampler = make_sampler(sampler, sampler_seed, n_startup_trials, worker_index,
                                  len(study.get_trials(deepcopy=False)))
    return study


def _set_readable_attrs(study: optuna.Study, settings: StudySettings, stored: Mapping[str, Any]) -> None:
    """The objective's name and every setting as its own user attribute (for optuna-dashboard and
    ``trials_dataframe``)."""
    if study.metric_names is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names([settings.metric_name])
    for key, value in settings.readable(stored).items():
        study.set_user_attr(key, value)
    study.set_user_attr("objective", settings.objective_description)


def _pick(d: Mapping[str, Any], keys: Iterable[str]) -> dict[str, Any]:
    return {k: d.get(k) for k in keys}


def stored_settings(study: optuna.Study) -> dict[str, Any]:
    """The settings a study was created with, as :func:`open_study` stored them (``StudySettings.to_dict``).

    Raises:
        ValueError: if the study was not created by :func:`open_study`.
    """
    stored = study.user_attrs.get("settings")
    if not isinstance(stored, dict):
        raise ValueError(f"study {study.study_name!r} was not created by tuning.open_study (no 'settings' attribute)")
    return stored


def study_summary(study: optuna.Study) -> dict[str, Any]:
    """Counts per state, the finished count and the best trial (JSON-friendly)."""
    trials = study.get_trials(deepcopy=False)
    counts: dict[str, int] = {}
    for t in trials:
        counts[t.state.name] = counts.get(t.state.name, 0) + 1
    out: dict[str, Any] = {"study": study.study_name, "states": counts, "finished": sum(map(is_finished, trials))}
    with contextlib.suppress(ValueError):
        best = study.best_trial
        hyperparams = best.user_attrs.get("hyperparams")
        # a trial of an earlier version spelled its set differently (net_arch, noise_std): as constructor keywords
        out.update(best_trial=best.number, best_value=best.value, best_params=best.params,
                   best_hyperparams=normalize_preset(hyperparams) if isinstance(hyperparams, dict) else hyperparams)
    return out
