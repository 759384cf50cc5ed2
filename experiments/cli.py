"""sb3-hcmix: train, evaluate and compare AeBS-deployment algorithms, and regenerate the paper's figures.

Which algorithm deploys AeBSs best, and by how much?

    sb3-hcmix compare --budget quick --workers 2   # ~5 min on 2 idle cores: table, CSV/JSON, plots in results/compare-quick
    sb3-hcmix compare --budget paper --workers 8   # the paper's sizes, 5 seeds
    sb3-hcmix reproduce fig4 --budget quick        # one of the paper's figures (fig3 ... fig7, or all)
    sb3-hcmix train --algo hcmix --timesteps 5000 --seed 0 --out runs/hcmix-s0
    sb3-hcmix evaluate runs/hcmix-s0               # docs/MODEL.md §9 metrics + random / k-means / optimized references

Every command is resumable: rerunning it skips finished runs and redoes unfinished ones; Ctrl-C leaves no corrupt
file. --workers W runs independent runs in W processes (one torch thread each); --ray-address HOST:PORT runs them
as tasks on a Ray cluster of several machines (docs/CLUSTER.md).
"""

# ~600 lines on purpose: the whole command line in one place (five subcommands, their options and their one-line
# errors); the work itself is in the modules it calls (compare, reproduce, evaluate, training, experiments.tune_cli).

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from env import AeBSConfig
from env.references import OPTIMIZER_TIME_LIMIT_S
from experiments.algorithms import ALGOS, CENTRALIZED_ALGOS, DISPLAY_NAMES, PAPER_ALGOS
from experiments.argtypes import non_negative_int, positive_float, positive_int
from experiments.options import CONFIG_OPTIONS, config_flag, parse_assignments
from experiments.options import add_config_options as add_config_fields

PROG = "sb3-hcmix"

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(AeBSConfig)}


# ============================================================================================== argument types
def algo_list(text: str) -> list[str]:
    """``hcmix,qmix`` / ``all`` / ``paper`` / ``centralized`` -> algorithm names (validated)."""
    out: list[str] = []
    for token in (t.strip() for t in text.split(",")):
        if not token:
            continue
        if token == "all":
            out.extend(ALGOS)
        elif token == "paper":
            out.extend(PAPER_ALGOS)
        elif token == "centralized":
            out.extend(CENTRALIZED_ALGOS)
        elif token in ALGOS:
            out.append(token)
        else:
            raise argparse.ArgumentTypeError(
                f"unknown algorithm {token!r} (choose from {', '.join(ALGOS)}, or all / paper / centralized)"
            )
    if not out:
        raise argparse.ArgumentTypeError("needs at least one algorithm")
    return out


def torch_device(text: str) -> str:
    """A torch device string (``cpu``, ``cuda``, ``cuda:1``, ``mps``, ``auto``), checked by torch."""
    if text == "auto":
        return text
    import torch

    try:
        torch.device(text)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(f"must be auto or a torch device such as cpu, cuda, cuda:0, got {text!r}") \
            from None
    return text


PARAMS_HELP = ("hyperparameters on top of --hyperparams, rl-baselines3-zoo style: KEY=VALUE (or KEY:VALUE) items, "
               "values in JSON, e.g. --params learning_rate=3e-4 batch_size=128 net_arch=[128,128]")


def add_params_option(parser: Any) -> None:
    """``--params KEY=VALUE ...``: hyperparameter overrides (train, compare, reproduce; tune: pinned values)."""
    parser.add_argument("--params", dest="params", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                        help=PARAMS_HELP)


def parse_params(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """The ``--params`` items as a dict (a malformed item is an argparse error naming it)."""
    try:
        return parse_assignments(getattr(args, "params", None))
    except ValueError as exc:
        parser.error(f"argument --params: {exc}")


def resolve_and_check_hyperparams(algo: str, config: AeBSConfig, source: str, params: dict[str, Any],
                                  parser: argparse.ArgumentParser, timesteps: int | None = None,
                                  config_note: bool = True, n_envs: int | None = None) -> dict[str, Any]:
    """``--hyperparams`` with ``--params`` on top, built once (a bad set is one argparse error naming its option);
    prints a warning to stderr when ``timesteps`` leave no gradient step and, with ``config_note``, when a tuned
    preset (or ``long``, made of one) was tuned on another configuration than ``config``."""
    from experiments.algorithms import (
        check_hyperparams,
        merge_hyperparams,
        no_learning_warning,
        preset_origin,
        resolve_preset,
    )
    from sb3_hcmix.presets import tuned_config_note

    try:
        base = resolve_preset(algo, source, n_envs=n_envs or 1)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        parser.error(f"argument --hyperparams: {exc}")
    hp = merge_hyperparams(base, params)
    try:
        check_hyperparams(algo, config, hp)  # before anything is written
    except (ValueError, TypeError) as exc:
        blame = "--params" if any(f"hyperparameter {k}=" in str(exc) for k in params) else "--hyperparams"
        parser.error(f"argument {blame} ({algo}): {exc}")
    origin, origin_algo = preset_origin(algo, source)
    note = tuned_config_note(origin, origin_algo, dataclasses.asdict(config), n_envs=n_envs) if config_note else None
    if note:
        print(f"{PROG}: warning: {note}", file=sys.stderr)
    if timesteps is not None:
        note = no_learning_warning(algo, timesteps, hp)
        if note:
            print(f"{PROG}: {DISPLAY_NAMES[algo]}: {note}", file=sys.stderr)
    return hp


# ============================================================================================== option groups
def add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per useful AeBSConfig field (validated by AeBSConfig itself), plus ``--env-set``."""
    g = parser.add_argument_group("environment (AeBSConfig; default: the budget's / the paper's defaults)")
    add_config_fields(g, dest_prefix="cfg_")
    g.add_argument("--env-set", dest="env_set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other AeBSConfig field (value parsed as JSON), repeatable, e.g. --env-set pilot_ratio=1e-3")


def config_overrides(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """The AeBSConfig fields set on the command line (``--env-set`` first, named options win)."""
    data: dict[str, Any] = {}
    for item in getattr(args, "env_set", []) or []:
        if "=" not in item:
            parser.error(f"argument --env-set: expected FIELD=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip().replace("-", "_")
        if key not in _CONFIG_FIELDS:
            parser.error(f"argument --env-set: unknown AeBSConfig field {key!r} (known: {', '.join(sorted(_CONFIG_FIELDS))})")
        try:
            data[key] = json.loads(raw)
        except json.JSONDecodeError:
            data[key] = raw  # a bare string, e.g. scenario=urban
    for field, _kind, _text in CONFIG_OPTIONS:
        value = getattr(args, f"cfg_{field}", None)
        if value is not None:
            data[field] = value
    return data


def _named_config_fields(args: argparse.Namespace) -> set[str]:
    """Fields given through their own option (``--n-aebs``), not through ``--env-set``."""
    return {field for field, *_ in CONFIG_OPTIONS if getattr(args, f"cfg_{field}", None) is not None}


def validate_config(data: dict[str, Any], parser: argparse.ArgumentParser, base: dict[str, Any] | None = None,
                    named_fields: set[str] | None = None) -> None:
    """Build the AeBSConfig once so that a bad value is an argparse error naming the option (exit code 2).

    ``named_fields``: the fields set by their own option; the others came from ``--env-set`` and are blamed on it.
    """
    try:
        AeBSConfig.from_dict({**(base or {}), **data})
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        named = [f for f in data if f in msg]
        if named:
            field = max(named, key=len)  # the most specific field name in the message
            by_option = field in named_fields if named_fields is not None else \
                any(f == field for f, *_ in CONFIG_OPTIONS)
            option = config_flag(field) if by_option else f"--env-set {field}"
            parser.error(f"argument {option}: {msg}")
        parser.error(f"invalid environment configuration: {msg}")


def add_experiment_options(parser: argparse.ArgumentParser, command: str) -> None:
    """Options shared by ``compare`` and ``reproduce``."""
    from experiments.budgets import BUDGETS, describe_budget

    default_algos = "hcmix,qmix,vdn,iddpg,ddpg" if command == "compare" else "hcmix,qmix,vdn,iddpg"
    g = parser.add_argument_group("experiment")
    g.add_argument("--budget", choices=sorted(BUDGETS), default=None,
                   help="run budget (default quick): " + " | ".join(describe_budget(b) for b in BUDGETS.values()))
    g.add_argument("--algos", type=algo_list, default=None, metavar="A,B,...",
                   help=f"algorithms, comma-separated, from {', '.join(ALGOS)} (or all / paper / centralized); "
                        f"default {default_algos}")
    g.add_argument("--seeds", type=positive_int, default=None, metavar="K",
                   help="training seeds per algorithm and setting (default: the budget's)")
    g.add_argument("--timesteps", type=positive_int, default=None, metavar="N",
                   help="environment steps per run (default: the budget's)")
    g.add_argument("--hyperparams", default=None, metavar="default|paper|long|resampled|residual|tuned|FILE",
                   help="the preset (constructor keywords of each algorithm): built-in default, the paper's Table 2, "
                        "long (the tuned keywords with a decaying rate, for ~100k-step runs), resampled (HCMIX/QMIX/"
                        "VDN-DDPG on layouts that change every episode), residual (HCMIX/QMIX/VDN-DDPG with "
                        "residual actions around a site hint), the tuned presets, or "
                        "a JSON / YAML file (one dict for every algorithm, or {algo: dict}) (default: long for "
                        "compare --budget paper, default otherwise)")
    add_params_option(g)
    g.add_argument("--eval-episodes", type=positive_int, default=None, metavar="N",
                   help="deterministic evaluation episodes per run (default 10, docs/MODEL.md §9)")
    g.add_argument("--no-optimizer", dest="optimizer", action="store_false",
                   help="skip the (slow) optimized-layout reference; 'fraction of optimized' is then blank")
    g.add_argument("--out", default=None, metavar="DIR",
                   help=f"output directory (default results/{command}-<budget>)")
    if command in ("compare", "reproduce"):
        default_copies = "the budget's, 4 for quick, 16 for paper" if command == "compare" else "1"
        g.add_argument("--n-envs", type=positive_int, default=None, metavar="N",
                       help="env copies each run trains on at once, stepped in one batched simulation; --timesteps "
                            f"counts the steps of all copies (default: {default_copies})")
    if command == "compare":
        g.add_argument("--eval-layouts", choices=("training", "held-out"), default="training",
                       help="held-out: also score every run on held-out uniform and hotspot layouts it never saw "
                            "(a second table, compare_held_out.json) (default training: the runs' own layouts only)")
    w = parser.add_argument_group("parallelism and resumption")
    w.add_argument("--workers", type=positive_int, default=1, metavar="W",
                   help="worker processes on this machine, one torch thread each (default 1)")
    w.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                   help="run every run as a Ray task (one CPU each, retried if its worker dies) on the Ray cluster "
                        "at this address (what `ray start --head` prints); the tables, plots and run directories "
                        "are written here, under --out. Needs pip install 'sb3-hcmix[cluster]'; docs/CLUSTER.md")
    w.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars (default: on a terminal only)")
    add_config_options(parser)


# ============================================================================================== parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for add in (_add_train_parser, _add_evaluate_parser, _add_compare_parser, _add_reproduce_parser,
                _add_tune_parser):
        add(sub)
    return parser


def _add_train_parser(sub: Any) -> None:
    """``train`` and its options."""
    p = sub.add_parser("train", help="train one algorithm on one configuration (one run directory)",
                       description="Train one algorithm, evaluate it (docs/MODEL.md §9) and save model, metrics and "
                                   "config into --out atomically. Rerunning with the same options skips a finished "
                                   "run; an unfinished directory is redone.")
    p.add_argument("--algo", required=True, choices=list(ALGOS),
                   help="; ".join(f"{a}: {DISPLAY_NAMES[a]}" for a in ALGOS))
    p.add_argument("--timesteps", type=positive_int, default=5000, metavar="N", help="environment steps (default 5000)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="training seed (default 0)")
    p.add_argument("--n-envs", type=positive_int, default=1, metavar="N",
                   help="env copies trained on at once, stepped in one batched simulation; --timesteps counts the "
                        "steps of all copies (default 1)")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory to create")
    p.add_argument("--hyperparams", default="default", metavar="default|paper|long|resampled|residual|tuned|FILE",
                   help="the preset (constructor keywords of the algorithm): built-in default, the paper's Table 2, "
                        "long (the tuned keywords with a decaying rate, for ~100k-step runs), resampled (HCMIX/QMIX/"
                        "VDN-DDPG on layouts that change every episode, scaled to --n-envs), residual (the same, with "
                        "residual actions around a site hint), the tuned preset, or a "
                        "JSON / YAML file, e.g. an --export-best preset (default: default)")
    add_params_option(p)
    p.add_argument("--device", type=torch_device, default="cpu",
                   help="torch device (default cpu: far faster than a GPU for these small networks; auto, cuda, ...)")
    p.add_argument("--tensorboard-log", default=None, metavar="DIR",
                   help="write SB3's TensorBoard logs under DIR (run <algo>-seed<S>_<n>)")
    p.add_argument("--verbose", type=int, choices=(0, 1, 2), default=0, help="SB3's verbosity (default 0)")
    p.add_argument("--checkpoint-every", type=non_negative_int, default=0, metavar="N",
                   help="save the model and its replay buffer every N environment steps into DIR/checkpoints/ "
                        "(SB3's CheckpointCallback; file names count SB3 timesteps: n_aebs per env step for iddpg; "
                        "default 0: none)")
    p.add_argument("--eval-episodes", type=positive_int, default=10, metavar="N",
                   help="deterministic evaluation episodes (default 10)")
    p.add_argument("--eval-seed", type=non_negative_int, default=None, metavar="S",
                   help="reset seed of the first evaluation episode (default 100000)")
    p.add_argument("--curve-every", type=non_negative_int, default=None, metavar="N",
                   help="environment steps between learning-curve evaluations (default: timesteps / 10; 0: none)")
    p.add_argument("--force", action="store_true", help="retrain even if --out holds a finished run")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: on a terminal only)")
    add_config_options(p)


def _add_evaluate_parser(sub: Any) -> None:
    """``evaluate`` and its options."""
    p = sub.add_parser("evaluate", help="evaluate a trained run directory against the references",
                       description="Deployment EE, episode EE, capacity and energy (docs/MODEL.md §9) of the model in DIR "
                                   "on deterministic episodes, with the random / k-means / optimized layouts on the "
                                   "same UE layouts and transmit powers. Writes DIR/evaluation.json. DIR/model.zip "
                                   "is unpickled (it can run code): evaluate only runs from a trusted source.")
    p.add_argument("run_dir", metavar="DIR", help="a run directory written by train / compare / reproduce")
    p.add_argument("--episodes", type=positive_int, default=None, metavar="N",
                   help="evaluation episodes (default: the run's)")
    p.add_argument("--eval-seed", type=non_negative_int, default=None, metavar="S",
                   help="reset seed of the first episode (default: the run's)")
    p.add_argument("--random-layouts", type=positive_int, default=500, metavar="N",
                   help="random layouts averaged for the random reference (default 500)")
    p.add_argument("--optimizer-starts", type=positive_int, default=8, metavar="STARTS",
                   help="starts of the layout optimizer (default 8, docs/MODEL.md §5)")
    p.add_argument("--optimizer-time-limit", type=positive_float, default=OPTIMIZER_TIME_LIMIT_S, metavar="SECONDS",
                   help="wall-clock safety net of one optimizer run; the optimizer's budget is its starts, so the "
                        f"result depends only on the seed unless this binds (reported) (default {OPTIMIZER_TIME_LIMIT_S:g})")
    p.add_argument("--no-optimizer", dest="optimizer", action="store_false", help="skip the optimized reference")
    p.add_argument("--eval-layouts", choices=("training", "held-out"), default="training",
                   help="the run's own UE layouts, or held-out ones it never saw (uniform and hotspots, reset seeds "
                        "from 9000000; written to DIR/evaluation_held_out.json) (default training)")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar of the reference computation (default: on a terminal only)")


def _add_compare_parser(sub: Any) -> None:
    """``compare`` and its options."""
    p = sub.add_parser("compare", help="train every algorithm on one configuration and print one table",
                       description="Train every algorithm (default: the paper's four + DDPG on the joint env) for "
                                   "several seeds on one configuration, evaluate, and print per algorithm: deployment "
                                   "EE mean ± 95% CI, episode EE, capacity, energy, fraction of the optimized layout, "
                                   "normalised score vs random/k-means, training time. Writes compare.csv/json, "
                                   "learning_curves.png, deployment_ee.png and deployment_maps.png to --out.")
    add_experiment_options(p, "compare")


def _add_reproduce_parser(sub: Any) -> None:
    """``reproduce`` and its options."""
    from experiments.sweeps import FIGURES

    p = sub.add_parser("reproduce", help="regenerate the paper's result figures (fig3 ... fig7, all)",
                       description="The paper's sweeps with its four algorithms: "
                                   + "; ".join(f"{f.name}: {f.title} ({f.x_field} in {list(f.x_values)}"
                                               + (f" x {f.series_field} in {list(f.series_values)}" if f.series_field
                                                  else "") + ")" for f in FIGURES.values())
                                   + ". Writes <fig>.png (paper layout), <fig>_deployment.png, <fig>.csv, <fig>.json.")
    p.add_argument("figures", nargs="+", choices=[*FIGURES, "all"], metavar="FIGURE",
                   help=f"one or more of {', '.join(FIGURES)}, or all")
    p.add_argument("--plot-metric", choices=("episode", "deployment"), default="episode",
                   help="what <fig>.png shows: episode means with flight (the paper's quantity, default) or the "
                        "final deployment")
    p.add_argument("--obs-modes", nargs="+", choices=("paper", "local"), default=None, metavar="MODE",
                   help="observation modes each figure is run in (default: paper local: the paper's observation for "
                        "its figures, the local one beside it; --env-set obs_mode=... runs that mode only)")
    add_experiment_options(p, "reproduce")


def _add_tune_parser(sub: Any) -> None:
    """``tune``: the tuning package's own options, or a stub that explains why it is unavailable."""
    try:
        # the search spaces and the study import optuna (the [tune] extra); the README's main job installs only
        # [experiments], so they are imported here, where a missing optuna leaves the stub, not a traceback
        import tuning.spaces  # noqa: F401
        import tuning.study  # noqa: F401
        from experiments.tune_cli import add_tune_arguments
    except Exception as exc:  # ImportError, or a half-written module: keep the rest of the CLI usable
        p = sub.add_parser("tune", help="tune hyperparameters with Optuna (unavailable: see --help)",
                           description=f"unavailable: the tuning package could not be imported ({exc})")
        p.add_argument("rest", nargs=argparse.REMAINDER)
        from experiments.options import missing_extra_message

        p.set_defaults(tune_unavailable=missing_extra_message(exc) or f"{type(exc).__name__}: {exc}")
        return
    p = sub.add_parser("tune", help="tune hyperparameters of one algorithm with Optuna (resumable, multi-machine)",
                       description="Run, resume or join an Optuna study; export the best trial as a preset for "
                                   "--hyperparams tuned / FILE.json.")
    add_tune_arguments(p)


def _version() -> str:
    try:
        from sb3_hcmix import __version__

        return __version__
    except Exception:
        return "?"


# ============================================================================================== commands
def cmd_train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from experiments.rundir import check_replaceable_run, is_done, read_json
    from experiments.specs import DEFAULT_EVAL_SEED, EvalSettings, TrainSpec
    from experiments.training import execute_train

    overrides = config_overrides(args, parser)
    validate_config(overrides, parser, named_fields=_named_config_fields(args))
    params = parse_params(args, parser)
    hp = resolve_and_check_hyperparams(args.algo, AeBSConfig.from_dict(overrides), args.hyperparams, params, parser,
                                       timesteps=args.timesteps, n_envs=args.n_envs)
    source = args.hyperparams + "".join(f" {k}={json.dumps(v)}" for k, v in params.items())
    curve_every = args.curve_every if args.curve_every is not None else max(1, args.timesteps // 10)
    ev = EvalSettings(n_episodes=args.eval_episodes,
                      seed=DEFAULT_EVAL_SEED if args.eval_seed is None else args.eval_seed,
                      curve_every=curve_every, curve_episodes=min(3, args.eval_episodes))
    spec = TrainSpec(algo=args.algo, config=AeBSConfig.from_dict(overrides).to_dict(), hyperparams=hp,
                     hyperparams_source=source, timesteps=args.timesteps, seed=args.seed, eval=ev,
                     n_envs=args.n_envs)
    out = Path(args.out)
    if args.tensorboard_log is not None:
        tb, run = Path(os.path.abspath(args.tensorboard_log)), Path(os.path.abspath(out))
        if tb == run or run in tb.parents:
            parser.error(f"argument --tensorboard-log: {args.tensorboard_log!r} is inside --out {args.out!r}, which "
                         "is written atomically as a whole; choose a directory outside it, e.g. runs/tb")
    if not is_done(out) or args.force:
        try:
            check_replaceable_run(out)
        except FileExistsError as exc:
            parser.error(f"argument --out: {exc}")
    else:
        try:
            old = read_json(out / "spec.json")
        except (OSError, ValueError) as exc:
            parser.error(f"argument --out: {out} holds a finished run without a readable spec.json ({exc}); "
                         "choose another --out")
        try:  # the run key covers every setting (a run written before the preset format changed has the same key)
            same = TrainSpec.from_dict(old).key == spec.key
        except (KeyError, TypeError, ValueError):
            same = False
        if not same:
            parser.error(f"argument --out: {out} holds a finished run with different settings; "
                         "choose another --out or pass --force to replace it")
        print(f"{out}: already finished (same settings); nothing to do (--force retrains)", file=sys.stderr)
    metrics = execute_train(spec, out, progress=args.progress, force=args.force, device=args.device,
                            tensorboard_log=args.tensorboard_log, verbose=args.verbose,
                            checkpoint_every=args.checkpoint_every)
    print_run_summary(metrics, out)
    return 0


def print_run_summary(metrics: dict[str, Any], out: Path) -> None:
    from experiments.tables import fmt

    summary = metrics["evaluation"]["summary"]
    name = DISPLAY_NAMES.get(metrics["algo"], metrics["algo"])

    def cell(key: str, pattern: str) -> str:
        s = summary[key]
        return fmt(s["mean"] if s["mean"] is not None else math.nan,
                   s["half_width"] if s["half_width"] is not None else math.nan, pattern)

    print(f"{name}, seed {metrics['seed']}, {metrics['timesteps']} env steps, trained in {metrics['train_wall_s']:.0f} s")
    print(f"  deployment EE {cell('deployment_ee_mbit_per_j', '{:.3f}')} Mbit/J; "
          f"episode EE {cell('episode_ee_mbit_per_j', '{:.3f}')} Mbit/J; "
          f"capacity {cell('episode_capacity_mbps', '{:,.0f}')} Mbit/s; "
          f"energy {cell('episode_power_w', '{:,.0f}')} J/step  (mean ± 95% CI over evaluation episodes)")
    print(f"  saved in {out} (model.zip, metrics.json, config.json); references: {PROG} evaluate {out}")


def cmd_evaluate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from experiments.evaluate import evaluate_run_dir, print_evaluation

    run_dir = Path(args.run_dir)
    try:
        doc = evaluate_run_dir(run_dir, episodes=args.episodes, eval_seed=args.eval_seed,
                               n_random_layouts=args.random_layouts,
                               optimizer_starts=args.optimizer_starts if args.optimizer else None,
                               optimizer_time_limit_s=args.optimizer_time_limit, progress=args.progress,
                               eval_layouts=args.eval_layouts)
    except (FileNotFoundError, ValueError, TypeError) as exc:  # no run, or a damaged / foreign model.zip
        parser.error(f"argument DIR: {exc}")
    if args.json:
        summary = doc["summary"] if "summary" in doc else {d: part["summary"] for d, part in doc["held_out"].items()}
        print(json.dumps(summary, indent=1))
    else:
        print_evaluation(doc)
    return 0


def _experiment_options(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Any:
    from experiments.budgets import get_budget
    from experiments.sweeps import ExperimentOptions

    budget = get_budget(args.budget or "quick")
    overrides = config_overrides(args, parser)
    validate_config(overrides, parser, base=budget.config, named_fields=_named_config_fields(args))
    algos = list(dict.fromkeys(args.algos)) if args.algos else None
    params = parse_params(args, parser)
    if args.hyperparams is not None or params:
        used = algos or (budget.compare_algos if args.command == "compare" else PAPER_ALGOS)
        config = AeBSConfig.from_dict({**budget.config, **overrides})
        source = args.hyperparams or (budget.compare_preset if args.command == "compare" else "default")
        for algo in used:  # one model built per algorithm: a bad set fails here, not in every run of the sweep
            # reproduce runs each figure on its own configurations, not on this base one
            resolve_and_check_hyperparams(algo, config, source, params, parser,
                                          timesteps=args.timesteps, config_note=args.command != "reproduce",
                                          n_envs=getattr(args, "n_envs", None) or budget.n_envs)
    if args.ray_address is not None:
        _check_ray_address(args.ray_address, parser)
    return ExperimentOptions(budget=budget.name, algos=algos, seeds=args.seeds, timesteps=args.timesteps,
                             config=overrides, hyperparams=args.hyperparams, params=params, eval_episodes=args.eval_episodes,
                             optimizer=args.optimizer, workers=args.workers, ray_address=args.ray_address,
                             out=args.out, progress=args.progress, n_envs=getattr(args, "n_envs", None),
                             eval_layouts=getattr(args, "eval_layouts", "training"))


def _check_ray_address(address: str, parser: argparse.ArgumentParser) -> None:
    """Fail fast (exit 2) on a Ray cluster that cannot be used, before anything is written."""
    from tuning.cluster import ClusterError, check_reachable

    try:
        check_reachable(address)
    except (ValueError, ClusterError) as exc:
        parser.error(f"argument --ray-address: {exc}")
    try:
        import ray  # noqa: F401
    except ModuleNotFoundError:
        parser.error("argument --ray-address: needs Ray, which is not installed: pip install 'sb3-hcmix[cluster]'")


def cmd_compare(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from experiments.compare import run_compare
    from tuning.cluster import ClusterError

    opts = _experiment_options(args, parser)
    try:
        return run_compare(opts)
    except FileExistsError as exc:  # --out is someone else's folder: refused before any work
        parser.error(f"argument --out: {exc}")
    except ClusterError as exc:  # e.g. the cluster refused the connection (its token): nothing has run
        parser.error(f"argument --ray-address: {exc}")


def cmd_reproduce(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from experiments.reproduce import parse_figures, run_reproduce
    from tuning.cluster import ClusterError

    opts = dataclasses.replace(_experiment_options(args, parser), obs_modes=args.obs_modes)
    try:
        return run_reproduce(parse_figures(args.figures), opts, metric_kind=args.plot_metric)
    except FileExistsError as exc:  # --out is someone else's folder: refused before any work
        parser.error(f"argument --out: {exc}")
    except ClusterError as exc:  # e.g. the cluster refused the connection (its token): nothing has run
        parser.error(f"argument --ray-address: {exc}")


def cmd_tune(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    reason = getattr(args, "tune_unavailable", None)
    if reason is not None:
        print(f"{PROG} tune: error: hyperparameter tuning is not available in this installation: {reason}",
              file=sys.stderr)
        return 2
    from experiments.tune_cli import run_tune

    return int(run_tune(args) or 0)


COMMANDS = {"train": cmd_train, "evaluate": cmd_evaluate, "compare": cmd_compare, "reproduce": cmd_reproduce,
            "tune": cmd_tune}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sb3-hcmix``; returns the exit status (argparse errors exit with 2)."""
    from sb3_hcmix.utils import set_torch_threads

    set_torch_threads(None)  # one torch thread unless SB3_HCMIX_TORCH_THREADS says otherwise
    from tuning.interrupts import sigterm_as_interrupt
    from tuning.processes import exit_status

    parser = build_parser()
    args, unknown = parser.parse_known_args(list(argv) if argv is not None else None)
    if unknown and getattr(args, "tune_unavailable", None) is None:  # the unavailable tune's stub takes anything
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    sub = parser._subparsers._group_actions[0].choices[args.command]  # type: ignore[union-attr]
    previous = sigterm_as_interrupt()  # `kill` cleans up like Ctrl-C: no half-written run under its final name
    try:
        return COMMANDS[args.command](args, sub)
    except ModuleNotFoundError as exc:  # an optional extra (matplotlib, rich, tqdm, optuna, ...) is not installed
        from experiments.options import missing_extra_message

        message = missing_extra_message(exc)
        if message is None:
            raise
        print(f"{PROG} {args.command}: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"\n{PROG}: interrupted; finished runs are kept, rerun the same command to resume", file=sys.stderr)
        return exit_status(exc)
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
