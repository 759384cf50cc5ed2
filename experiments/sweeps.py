"""The paper's figure sweeps and the job lists of ``compare`` / ``reproduce``.

Figures (:data:`FIGURES`): fig3 number of UEs, fig4 number of AeBSs (8–14), fig5 channel scenario x number of
AeBSs, fig6 number of beams, fig7 mean transmit power; each with the paper's four algorithms. A :class:`Sweep` is the
list of jobs of one command (train runs and the reference files of their settings), each job once.

Run budgets (``quick``, ``paper``) are :mod:`experiments.budgets`; running the jobs (this process, a local process
pool, or a Ray cluster) is :mod:`experiments.execution`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from env import AeBSConfig
from experiments.specs import EvalSettings, Job, ReferenceSettings, ReferenceSpec, TrainSpec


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
