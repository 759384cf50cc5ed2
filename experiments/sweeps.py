"""The paper's figure sweeps and the job lists of ``compare`` / ``reproduce``.

Figures (:data:`FIGURES`): fig3 number of UEs, fig4 number of AeBSs (8–14), fig5 channel scenario x number of
AeBSs, fig6 number of beams, fig7 mean transmit power; each with the paper's four algorithms. A :class:`Sweep` is the
list of jobs of one command (train runs and the reference files of their settings), each job once.

What ``compare`` and ``reproduce`` share: their options (:class:`ExperimentOptions`), resolved over the run budget
(:func:`plan_sweep`; the budgets ``quick`` and ``paper`` are :mod:`experiments.budgets`), then executed
(:func:`execute_sweep`: this process, a local process pool, or a Ray cluster, through :mod:`experiments.execution`).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from env import AeBSConfig
from experiments.algorithms import resolve_preset
from experiments.budgets import Budget, get_budget
from experiments.execution import RunReport, collect_results, execute_jobs
from experiments.specs import EvalSettings, Job, ReferenceSettings, ReferenceSpec, TrainSpec
from sb3_hcmix.presets import merge_hyperparams


# ============================================================================================== figures
@dataclass(frozen=True)
class Figure:
    """One of the paper's result figures: which config field it sweeps and what it plots.

    Attributes:
        name: ``fig3`` ... ``fig7``.
        title: the paper's caption.
        x_field: AeBSConfig field on the x axis.
        x_label: axis label.
        x_values: the sweep.
        series_field: a second swept field drawn as separate lines (fig5: the channel scenario), or None.
        series_values: its values.
        panels: metrics of the panels, in the paper's order (``ee``, ``capacity``, ``energy``).
    """

    name: str
    title: str
    x_field: str
    x_label: str
    x_values: tuple[Any, ...]
    series_field: str | None = None
    series_values: tuple[Any, ...] = ()
    panels: tuple[str, ...] = ("ee",)

    def settings(self, base: Mapping[str, Any]) -> list[dict[str, Any]]:
        """The config overrides of every point of the sweep (series-major order), on top of ``base``."""
        series = self.series_values if self.series_field else (None,)
        out = []
        for s in series:
            for x in self.x_values:
                d = dict(base)
                d[self.x_field] = x
                if self.series_field:
                    d[self.series_field] = s
                out.append(d)
        return out


FIGURES: dict[str, Figure] = {
    "fig3": Figure("fig3", "Network performance vs number of UEs", "n_ues", "Number of UEs",
                   (50, 75, 100, 150, 200), panels=("ee", "capacity", "energy")),
    "fig4": Figure("fig4", "Network performance vs number of AeBSs", "n_aebs", "Number of AeBSs",
                   (8, 10, 12, 14), panels=("ee", "capacity", "energy")),
    "fig5": Figure("fig5", "Energy efficiency vs number of AeBSs under different channel conditions", "n_aebs",
                   "Number of AeBSs", (8, 10, 12, 14), series_field="scenario",
                   series_values=("suburban", "urban", "highrise_urban")),
    "fig6": Figure("fig6", "Energy efficiency vs number of mmWave beams", "n_beams", "Number of beams N_b",
                   (1, 2, 4, 6, 8, 10)),
    "fig7": Figure("fig7", "Energy efficiency vs mean transmit power", "tx_power_mean_w",
                   "Mean transmit power (W)", (10.0, 15.0, 20.0, 25.0, 30.0)),
}


# ============================================================================================== job lists
@dataclass
class Sweep:
    """The jobs of one command: train runs and the reference files of their settings."""

    name: str
    train: list[TrainSpec] = field(default_factory=list)
    references: dict[str, ReferenceSpec] = field(default_factory=dict)  #: by setting slug

    @property
    def jobs(self) -> list[Job]:
        """Every job, each key once (settings shared by several figures are run once)."""
        seen: dict[str, Job] = {}
        for job in [*self.references.values(), *self.train]:
            seen.setdefault(job.key, job)
        return list(seen.values())

    def add_setting(
        self,
        config: Mapping[str, Any],
        algos: Sequence[str],
        seeds: Sequence[int],
        timesteps: int,
        hyperparams: Mapping[str, dict[str, Any]],
        hyperparams_source: str,
        eval_settings: EvalSettings,
        reference_settings: ReferenceSettings,
        n_envs: int = 1,
    ) -> None:
        cfg = AeBSConfig.from_dict(dict(config)).to_dict()  # validates and fills every field
        ref = ReferenceSpec(config=cfg, eval=eval_settings, references=reference_settings)
        self.references.setdefault(ref.setting, ref)
        # A setting shared by several figures is added once per figure: keep each run once, or the tables would
        # count one seed several times (and report a zero-width interval).
        known = {spec.key for spec in self.train}
        for algo in algos:
            for seed in seeds:
                spec = TrainSpec(algo=algo, config=cfg, hyperparams=hyperparams[algo],
                                 hyperparams_source=hyperparams_source, timesteps=int(timesteps), seed=int(seed),
                                 eval=eval_settings, n_envs=int(n_envs))
                if spec.key not in known:
                    known.add(spec.key)
                    self.train.append(spec)


# ============================================================================================== planning and running
@dataclass
class ExperimentOptions:
    """What ``compare`` and ``reproduce`` share (the CLI fills it; ``None`` means "the budget's value").

    Attributes:
        budget: the run budget, ``quick`` or ``paper`` (:mod:`experiments.budgets`).
        algos: algorithms (None: the command's default).
        seeds: number of training seeds.
        timesteps: environment steps per run.
        config: AeBSConfig overrides on top of the budget's config.
        hyperparams: the preset: ``default`` / ``paper`` / ``long`` / ``tuned`` / a JSON or YAML file (None: the
            budget's ``compare_preset`` for ``compare``, ``default`` for ``reproduce``).
        params: hyperparameters set on top of ``hyperparams`` for every algorithm (``--params KEY=VALUE``).
        eval_episodes: evaluation episodes per run.
        optimizer: whether to compute the optimized-layout reference (slow).
        workers: worker processes on this machine.
        ray_address: ``HOST:PORT`` of a Ray cluster that runs the jobs (None: this machine), docs/CLUSTER.md.
        out: output directory.
        progress: progress bars (None: only on a terminal).
        obs_modes: ``reproduce`` only: the observation modes each figure is run in (None: ``("paper", "local")``,
            the paper's observation for the figures and the local one beside it; an ``obs_mode`` in ``config`` wins).
        n_envs: env copies each run trains on at once (one batched simulation; None: the budget's for ``compare``,
            1 for ``reproduce``, whose budgets are for one copy).
        eval_layouts: ``compare`` only: ``"held-out"`` also scores every run on held-out layouts
            (:func:`experiments.evaluate.evaluate_run_dir`), printed as a second table.
    """

    budget: str = "quick"
    algos: Sequence[str] | None = None
    seeds: int | None = None
    timesteps: int | None = None
    config: Mapping[str, Any] = field(default_factory=dict)
    hyperparams: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    eval_episodes: int | None = None
    optimizer: bool = True
    workers: int = 1
    ray_address: str | None = None
    out: str | Path | None = None
    progress: bool | None = None
    obs_modes: Sequence[str] | None = None
    n_envs: int | None = None
    eval_layouts: str = "training"


def resolved_settings(opts: ExperimentOptions, budget: Budget) -> tuple[EvalSettings, ReferenceSettings]:
    """The budget's evaluation / reference settings with the options' overrides."""
    ev = budget.eval
    if opts.eval_episodes is not None:
        ev = dataclasses.replace(ev, n_episodes=opts.eval_episodes, curve_episodes=min(ev.curve_episodes, opts.eval_episodes))
    refs = budget.references
    if not opts.optimizer:
        refs = dataclasses.replace(refs, optimizer_starts=None)
    return ev, refs


def base_config(opts: ExperimentOptions, budget: Budget) -> dict[str, Any]:
    """The budget's config with the command-line overrides, validated (``ValueError`` names the field)."""
    return AeBSConfig.from_dict({**budget.config, **dict(opts.config)}).to_dict()


@dataclass(frozen=True)
class SweepPlan:
    """What ``compare`` and ``reproduce`` resolve from the options and the budget before building their sweeps."""

    budget: Budget
    algos: tuple[str, ...]
    n_seeds: int
    timesteps: int
    source: str  #: the preset (default / paper / tuned / file)
    hyperparams: dict[str, dict[str, Any]]
    eval: EvalSettings
    references: ReferenceSettings
    config: dict[str, Any]


def plan_sweep(opts: ExperimentOptions, default_algos: Sequence[str], seeds_field: str, timesteps_field: str,
               default_preset: str = "default", n_envs: int = 1) -> SweepPlan:
    """Options over budget: ``seeds_field`` / ``timesteps_field`` name the budget's defaults for this command,
    ``default_preset`` the preset when ``opts.hyperparams`` is ``None``, ``n_envs`` the copies each run trains on
    (:func:`experiments.algorithms.resolve_preset` scales the ``resampled`` preset to them)."""
    budget = get_budget(opts.budget)
    algos = tuple(opts.algos) if opts.algos else tuple(default_algos)
    source = opts.hyperparams or default_preset
    params = dict(opts.params or {})
    ev, refs = resolved_settings(opts, budget)
    return SweepPlan(
        budget=budget,
        algos=algos,
        n_seeds=opts.seeds if opts.seeds is not None else getattr(budget, seeds_field),
        timesteps=opts.timesteps if opts.timesteps is not None else getattr(budget, timesteps_field),
        # the source names the overrides too (run_info.json, tables); the hash of the runs covers the values
        source=source + "".join(f" {k}={json.dumps(v)}" for k, v in params.items()),
        hyperparams={a: merge_hyperparams(resolve_preset(a, source, n_envs=n_envs), params) for a in algos},
        eval=ev,
        references=refs,
        config=base_config(opts, budget),
    )


def default_out(command: str, budget: str) -> Path:
    return Path("results") / f"{command}-{budget}"


def execute_sweep(sweep: Sweep, opts: ExperimentOptions, out: Path, log: Callable[[str], None]) -> tuple[
        RunReport, dict[str, dict[str, Any]]]:
    """Run (or resume) the sweep, here or on a Ray cluster, and load every finished result."""
    report = execute_jobs(sweep.jobs, out, workers=opts.workers, ray_address=opts.ray_address, progress=opts.progress,
                      log=log)
    results = collect_results(sweep.jobs, out)
    return report, results


def report_outcome(paths: Sequence[Path], wall: float, report: RunReport) -> int:
    """Print what a sweep command wrote, its wall time and its failed runs; return the exit status (1 on failures)."""
    print(f"wrote {', '.join(str(p) for p in paths)}")
    print(f"wall time {wall:.0f} s ({report.ran} run(s) executed, {report.skipped} already finished)")
    for key, err in report.failures:
        print(f"FAILED {key}: {err}", file=sys.stderr)
    return 1 if report.failures else 0
