"""``sb3-hcmix tune``: run (or resume, or join) an AeBS tuning study and export its best preset.

Examples::

    # 16 finished trials of HCMIX-DDPG on the default configuration, 2 worker processes, journal file under runs/tune
    sb3-hcmix tune --algo hcmix --max-trials 16 --workers 2
    # the same command again after an interruption finishes the remaining trials
    # several machines: the same command with one database URL
    sb3-hcmix tune --algo hcmix --max-trials 64 --storage postgresql://user:pw@db-host/optuna
    # write the best hyperparameters as a preset (train/compare/reproduce: --hyperparams tuned or a file)
    sb3-hcmix tune --algo hcmix --export-best --out sb3_hcmix/presets/tuned/hcmix.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

from env import AeBSConfig
from experiments.algorithms import ALGOS
from experiments.argtypes import non_negative_int, positive_float, positive_int
from experiments.options import add_config_options, parse_assignments


def _add(parser: argparse.ArgumentParser, *flags: str, **kwargs: Any) -> None:
    """``add_argument`` unless the parser already has the option (the main CLI may share config options)."""
    if any(flag in parser._option_string_actions for flag in flags):
        return
    parser.add_argument(*flags, **kwargs)


def add_tune_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``tune`` to ``parser`` (config options already present are left alone)."""
    _add_study_options(parser.add_argument_group("study"))
    _add_trial_options(parser.add_argument_group("each trial"))
    _add_export_options(parser.add_argument_group("export"))
    c = parser.add_argument_group("environment (AeBSConfig)")
    add_config_options(c)  # the one table of sb3-hcmix's options (dest: the field's name)
    _add(c, "--config", dest="config_file", default=None, metavar="JSON", help="AeBSConfig fields from a JSON file")
    _add(c, "--env-set", dest="env_set", action="append", default=[], metavar="FIELD=VALUE",
         help="any AeBSConfig field (JSON value); repeatable")


def _add_study_options(g: Any) -> None:
    """Which study, where it lives, how it samples and prunes, and how many trials this call runs."""
    from tuning.spaces import SEARCH_SPACES
    from tuning.study import DEFAULT_RUN_DIR, PRUNERS, SAMPLERS

    _add(g, "--algo", choices=list(ALGOS), default=None, help="algorithm to tune (required)")
    _add(g, "--max-trials", type=positive_int, default=None, metavar="N",
         help="the study's total target of finished trials, all workers and machines together (rl-baselines3-zoo's "
              "--max-total-trials; rerunning the command resumes and runs only the rest)")
    _add(g, "--n-trials", type=positive_int, default=None, metavar="N",
         help="run N new trials in this call (rl-baselines3-zoo's --n-trials); with --max-trials, stop at "
              "whichever comes first")
    _add(g, "--workers", type=positive_int, default=1, metavar="W",
         help="worker processes on this machine (with --ray-address: worker tasks on the cluster)")
    _add(g, "--ray-address", default=None, metavar="HOST:PORT",
         help="run the --workers as Ray tasks (one CPU each) on the Ray cluster at this address; --storage must then "
              "be a PostgreSQL / MySQL URL every node reaches (docs/CLUSTER.md); needs pip install "
              "'sb3-hcmix[cluster]'")
    _add(g, "--storage", default=None, metavar="URL_OR_PATH",
         help="Optuna storage: a database URL (postgresql://, mysql://, sqlite:///) shared by several machines, or "
              "a .journal/.log (journal) or .db (SQLite) file; default: <run-dir>/<study>/study.journal")
    _add(g, "--storage-env", default=None, metavar="VAR",
         help="read the password of the --storage URL from environment variable VAR (not visible in `ps`); "
              "PostgreSQL's drivers also read PGPASSWORD")
    _add(g, "--study", default=None, metavar="NAME",
         help="study name (default <algo>-default, or <algo>-<changed config fields>-<config hash>)")
    _add(g, "--run-dir", default=DEFAULT_RUN_DIR, help="root of the default storage (default %(default)s)")
    _add(g, "--space", default=None, choices=sorted(SEARCH_SPACES), help="search space (default: the algo's own)")
    _add(g, "--params", "--set", dest="fixed", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
         help="pin hyperparameters for every trial (JSON values; KEY:VALUE too), e.g. --params learning_starts=500 "
              "batch_size=128; --set is an alias; repeatable")
    _add(g, "--sampler", default="tpe", choices=list(SAMPLERS),
         help="tpe (default; multivariate, constant liar), random, cmaes (needs the cmaes package; categorical "
              "parameters are sampled at random), auto (= tpe)")
    _add(g, "--pruner", default="median", choices=list(PRUNERS),
         help="pruning of the periodic evaluations: median (default), halving (successive halving), hyperband, none")
    _add(g, "--n-startup-trials", type=non_negative_int, default=5, metavar="N",
         help="random trials before the sampler models the results and median pruning starts (default 5)")
    _add(g, "--sampler-seed", type=non_negative_int, default=None, metavar="S",
         help="seed of the sampler: one worker on a new study proposes the same trials for the same seed; each "
              "worker of --workers W gets its own stream (not reproducible trial by trial)")
    _add(g, "--progress", action=argparse.BooleanOptionalAction, default=None,
         help="a progress bar of finished trials and the best value (default: on a terminal only)")
    _add(g, "--timeout", type=positive_float, default=None, metavar="SECONDS",
         help="start no trial after this many seconds (running trials finish; rerun the command to go on)")
    _add(g, "--list-spaces", action="store_true", help="print the search spaces and exit")


def _add_trial_options(b: Any) -> None:
    """What one trial does: training steps, evaluations, seeds, heartbeats."""
    _add(b, "--timesteps", type=positive_int, default=3000, help="environment steps of training per seed")
    _add(b, "--eval-freq", type=non_negative_int, default=None,
         help="environment steps between the evaluations that feed the pruner (0: only at the end; default 1000)")
    _add(b, "--n-evaluations", type=positive_int, default=None, metavar="N",
         help="instead of --eval-freq: N evaluations per seed (eval-freq = timesteps // N), as rl-baselines3-zoo")
    _add(b, "--eval-episodes", type=positive_int, default=5, help="episodes per evaluation")
    _add(b, "--seeds", dest="n_seeds", type=positive_int, default=2, help="training seeds per trial (objective: mean)")
    _add(b, "--seed", type=non_negative_int, default=0, help="first training seed")
    _add(b, "--n-envs", type=positive_int, default=1,
         help="env copies per model, stepped in one batched simulation (--timesteps counts steps per copy)")
    _add(b, "--eval-layouts", choices=("training", "held-out"), default="training",
         help="UE layouts of the evaluations: the training config's, or held-out layouts (seeds disjoint from "
              "training, uniform and hotspots; the objective is their mean deployment EE) (default training)")
    _add(b, "--heartbeat-interval", type=positive_int, default=30, help="seconds between worker heartbeats")
    _add(b, "--grace-period", type=positive_int, default=120,
         help="seconds without heartbeat after which a running trial counts as interrupted")


def _add_export_options(e: Any) -> None:
    """``--export-best`` and ``--report``."""
    _add(e, "--export-best", action="store_true", help="write the best trial's hyperparameters as a preset file")
    _add(e, "--out", default=None, help="preset file of --export-best (default <run-dir>/<study>/best.json)")
    _add(e, "--report", action="store_true",
         help="after the trials (or alone, for an existing study): write trials.csv, the optimization history, the "
              "parameter importances and a parallel-coordinate plot, and print the best trial")
    _add(e, "--report-dir", default=None, metavar="DIR", help="directory of --report (default <run-dir>/<study>/report)")


def config_from_args(args: argparse.Namespace) -> AeBSConfig:
    """The AeBSConfig of the parsed options: defaults, then ``--config`` file, ``--env-set`` and named options."""
    existing = getattr(args, "config", None)
    if isinstance(existing, AeBSConfig):  # the main CLI may build it already
        return existing
    data: dict[str, Any] = {}
    path = getattr(args, "config_file", None)
    if path is None and isinstance(existing, (str, os.PathLike)):  # a main CLI's own --config FILE
        path = existing
    if path:
        try:
            loaded = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read --config {path!r}: {exc}") from exc
        data.update(loaded.get("config", loaded) if isinstance(loaded, dict) else {})
    data.update(parse_assignments(getattr(args, "env_set", None)))
    fields = {f.name for f in dataclasses.fields(AeBSConfig)}
    for name in fields:
        value = getattr(args, name, None)
        if value is not None and name not in ("config",):
            data[name] = value
    return AeBSConfig.from_dict(data)


def _warn_no_learning(algo: str, space: str | None, timesteps: int, fixed: dict[str, Any]) -> None:
    """Warn when trials of ``timesteps`` env steps would run no gradient step (learning_starts >= timesteps)."""
    from experiments.algorithms import no_learning_warning
    from tuning.spaces import get_space

    if "learning_starts" in fixed:
        note = no_learning_warning(algo, timesteps, fixed)
    else:
        param = {p.name: p for p in get_space(algo, space).params}.get("learning_starts")
        worst = max(param.choices) if param is not None and param.choices else None
        note = None if worst is None or timesteps > worst else (
            f"warning: --timesteps {timesteps} <= learning_starts {worst} that the space samples "
            f"(from {list(param.choices)}): those trials run no gradient step (pin --params learning_starts=N "
            "below --timesteps, or raise --timesteps)")
    if note:
        print(f"sb3-hcmix tune: {note}", file=sys.stderr)


def _configure_logging() -> None:
    import optuna

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    optuna.logging.set_verbosity(optuna.logging.INFO)


def _study_options(args: argparse.Namespace) -> dict[str, Any]:
    """Where the study lives and how it samples and prunes (``open_study`` / ``run_study`` keywords)."""
    from tuning.storage import with_password_from_env

    storage = with_password_from_env(args.storage, getattr(args, "storage_env", None))
    return dict(storage=storage, study_name=args.study, run_dir=args.run_dir, pruner=args.pruner,
                sampler_seed=args.sampler_seed, heartbeat_interval=args.heartbeat_interval,
                grace_period=args.grace_period, sampler=args.sampler, n_startup_trials=args.n_startup_trials)


def _trial_settings(args: argparse.Namespace) -> dict[str, Any]:
    """What each trial does (the ``TuneSettings`` fields besides the algorithm and the config)."""
    eval_freq = args.eval_freq if args.eval_freq is not None else 1000
    if getattr(args, "n_evaluations", None) is not None:
        if args.eval_freq is not None:
            raise ValueError("--eval-freq and --n-evaluations both set the evaluation frequency: give one")
        eval_freq = max(1, args.timesteps // args.n_evaluations)
    return dict(space=args.space, timesteps=args.timesteps, eval_freq=eval_freq, eval_episodes=args.eval_episodes,
                n_seeds=args.n_seeds, seed=args.seed, fixed=parse_assignments(args.fixed), n_envs=args.n_envs,
                eval_layouts=args.eval_layouts)


def _export_and_report(args: argparse.Namespace, study: Any) -> None:
    """Print the study's summary; ``--export-best`` and ``--report``."""
    from tuning.export import export_best
    from tuning.study import study_summary

    summary = study_summary(study)
    print(json.dumps(summary, indent=2, default=str))
    if args.export_best:
        out = args.out or Path(args.run_dir) / study.study_name / "best.json"
        print(f"wrote {export_best(study, out)}")
    if args.report:
        from tuning.report import write_report

        report = write_report(study, args.report_dir or Path(args.run_dir) / study.study_name / "report")
        for name in report["files"]:
            print(f"wrote {name}")
        for name, why in report["skipped"].items():
            print(f"no {name} plot: {why}")
        if "best_trial" in summary:
            print(f"best trial {summary['best_trial']}: {summary['best_value']:.4f} Mbit/J; the preset "
                  f"(constructor keywords, --hyperparams format): "
                  f"{json.dumps(summary.get('best_hyperparams'), sort_keys=True)}")


def run_tune(args: argparse.Namespace) -> int:
    """Run ``tune`` from parsed options; returns the exit status (0 ok, 2 invalid arguments, 1 failure)."""
    from experiments.study import TuneSettings, tune
    from tuning.cluster import ClusterError
    from tuning.spaces import SEARCH_SPACES
    from tuning.study import open_study

    if getattr(args, "list_spaces", False):
        for space in SEARCH_SPACES.values():
            print(space.describe())
        return 0
    try:
        if not getattr(args, "algo", None):
            raise ValueError(f"--algo is required (one of {list(ALGOS)})")
        config = config_from_args(args)
        max_trials = args.max_trials
        running = max_trials is not None or args.n_trials is not None
        if not running and not (args.export_best or args.report):
            raise ValueError("--max-trials N or --n-trials N is required (or --export-best / --report for an existing "
                             "study)")
        common = _study_options(args)
        trial = _trial_settings(args)
        if running:
            _warn_no_learning(args.algo, args.space, args.timesteps, trial["fixed"])
        _configure_logging()
        if running:
            study = tune(args.algo, config, n_trials=max_trials, n_new_trials=args.n_trials,
                              workers=args.workers, timeout=getattr(args, "timeout", None),
                              progress=getattr(args, "progress", None),
                              ray_address=getattr(args, "ray_address", None), **common, **trial)
        else:
            settings = TuneSettings(algo=args.algo, config=config, **trial)
            study = open_study(settings, create=False, **common)
        _export_and_report(args, study)
    except (ValueError, TypeError, FileNotFoundError, FileExistsError, ClusterError) as exc:
        print(f"sb3-hcmix tune: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"sb3-hcmix tune: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print("sb3-hcmix tune: interrupted; run the same command again to resume the study", file=sys.stderr)
        from tuning.processes import exit_status

        return exit_status(exc)  # 130 for Ctrl-C, 143 for SIGTERM
    return 0

