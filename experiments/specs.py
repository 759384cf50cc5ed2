"""What defines a job: the evaluation and reference settings, a train run's spec, a reference job's spec.

Keys are derived from the content of the spec (a hash of the config, the hyperparameters, the budget and the
evaluation settings), so changing any option gives a new run instead of silently reusing an old one, while the
same setting reached from two figures (e.g. the default configuration appears in every sweep) is run only once.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from env import AeBSConfig
from env.references import OPTIMIZER_TIME_LIMIT_S
from sb3_hcmix.presets import normalize_preset
from sb3_hcmix.serialization import content_hash

#: Reset seed of the first evaluation episode (kept far from the training seeds 0, 1, 2, ...).
DEFAULT_EVAL_SEED = 100_000
#: Version of the on-disk layout; bump it if the content of metrics.json changes incompatibly.
FORMAT_VERSION = 1

_DEFAULT_CONFIG = AeBSConfig().to_dict()


@dataclass(frozen=True)
class EvalSettings:
    """How a trained policy is evaluated (docs/MODEL.md §9) and how often during training (the learning curve).

    Attributes:
        n_episodes: final evaluation episodes (deterministic actions; §9 asks for >= 10).
        seed: reset seed of the first episode; episode k uses ``seed + k``, the same for every algorithm and seed.
        curve_every: environment steps between learning-curve points (0: only the start and the end).
        curve_episodes: episodes per learning-curve point (the first ``curve_episodes`` of the final ones).
    """

    n_episodes: int = 10
    seed: int = DEFAULT_EVAL_SEED
    curve_every: int = 0
    curve_episodes: int = 3

    def __post_init__(self) -> None:
        for name, minimum in (("n_episodes", 1), ("seed", 0), ("curve_every", 0), ("curve_episodes", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


@dataclass(frozen=True)
class ReferenceSettings:
    """Budget of the reference layouts (:func:`env.evaluation.reference_scores`).

    Attributes:
        n_random_layouts: random layouts averaged per episode (docs/MODEL.md §5: 500).
        optimizer_starts: starts of the optimizer (spec: 8); ``None`` skips it (fraction of optimized = NaN).
        optimizer_time_limit_s: wall-clock safety net of one optimizer run (``None``: none); the budget is the
            number of starts, so the optimized EE depends only on the seed unless this net binds (the reference
            file's ``optimizer_timed_out`` then says so, and the commands print it).
    """

    n_random_layouts: int = 500
    optimizer_starts: int | None = 8
    optimizer_time_limit_s: float | None = OPTIMIZER_TIME_LIMIT_S

    def __post_init__(self) -> None:
        if isinstance(self.n_random_layouts, bool) or not isinstance(self.n_random_layouts, int) or self.n_random_layouts < 1:
            raise ValueError(f"n_random_layouts must be an int >= 1, got {self.n_random_layouts!r}")
        if self.optimizer_starts is not None and (
            isinstance(self.optimizer_starts, bool) or not isinstance(self.optimizer_starts, int) or self.optimizer_starts < 1
        ):
            raise ValueError(f"optimizer_starts must be an int >= 1 or None, got {self.optimizer_starts!r}")
        limit = self.optimizer_time_limit_s
        if limit is not None and (not isinstance(limit, (int, float)) or not math.isfinite(limit) or limit <= 0):
            raise ValueError(f"optimizer_time_limit_s must be a number > 0 or None, got {limit!r}")


def setting_slug(config: Mapping[str, Any]) -> str:
    """Readable, unique directory name of a configuration: its non-default fields plus a content hash.

    E.g. ``default-1a2b3c4d`` or ``n_aebs=8,scenario=suburban-5e6f7a8b``. The hash covers the full config, so two
    configs never share a name; the readable part is capped so the name stays short.
    """
    diff = [f"{k}={config[k]}" for k in sorted(config) if _DEFAULT_CONFIG.get(k, object()) != config[k]]
    readable = ",".join(diff) if diff else "default"
    readable = re.sub(r"[^A-Za-z0-9_.,=+-]", "_", readable)[:80]
    return f"{readable}-{content_hash(config)}"


def describe_config(config: Mapping[str, Any]) -> str:
    """Short human description of the non-default fields of a config (``"defaults"`` if none)."""
    diff = [f"{k}={config[k]}" for k in sorted(config) if _DEFAULT_CONFIG.get(k, object()) != config[k]]
    return ", ".join(diff) if diff else "defaults"


@dataclass(frozen=True)
class TrainSpec:
    """Everything that defines one training run; its :attr:`key` is the run directory relative to the root.

    Attributes:
        algo: one of :data:`experiments.algorithms.ALGOS`.
        config: the full environment configuration (``AeBSConfig.to_dict()``).
        hyperparams: the preset given to :func:`experiments.algorithms.build_model` (constructor keywords).
        hyperparams_source: where it came from (``"default"``, ``"paper"``, ``"tuned"``, a file name).
        timesteps: environment steps of training.
        seed: training seed.
        eval: evaluation settings.
        n_envs: env copies trained on at once (one batched simulation, ``env.vec_env``); ``timesteps``
            counts the steps of all copies together. Part of :attr:`key` only when > 1 (earlier runs keep theirs).
    """

    algo: str
    config: dict[str, Any]
    hyperparams: dict[str, Any]
    hyperparams_source: str
    timesteps: int
    seed: int
    eval: EvalSettings = EvalSettings()
    n_envs: int = 1

    kind = "train"

    @property
    def setting(self) -> str:
        return setting_slug(self.config)

    @property
    def key(self) -> str:
        """``runs/<setting>/<algo>-<hash>/seed<S>``; the hash covers hyperparameters (in the preset reader's
        spelling), budget, evaluation and the number of env copies."""
        parts = [normalize_preset(self.hyperparams), self.timesteps, dataclasses.asdict(self.eval), FORMAT_VERSION,
                 {"n_envs": self.n_envs}]
        h = content_hash(parts)
        return f"runs/{self.setting}/{self.algo}-{h}/seed{self.seed}"

    def aebs_config(self) -> AeBSConfig:
        return AeBSConfig.from_dict(self.config)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "algo": self.algo,
            "config": self.config,
            "hyperparams": self.hyperparams,
            "hyperparams_source": self.hyperparams_source,
            "timesteps": self.timesteps,
            "seed": self.seed,
            "eval": dataclasses.asdict(self.eval),
            "n_envs": self.n_envs,
            "format_version": FORMAT_VERSION,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainSpec:
        return cls(
            algo=data["algo"],
            config=dict(data["config"]),
            hyperparams=normalize_preset(data["hyperparams"]),  # a spec.json of an earlier version: old spellings
            hyperparams_source=data.get("hyperparams_source", "?"),
            timesteps=int(data["timesteps"]),
            seed=int(data["seed"]),
            eval=EvalSettings(**data["eval"]),
            n_envs=int(data.get("n_envs", 1)),  # absent from spec.json of earlier versions
        )


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference layouts of one setting on the evaluation episodes of :attr:`eval`; one JSON file."""

    config: dict[str, Any]
    eval: EvalSettings
    references: ReferenceSettings = ReferenceSettings()

    kind = "reference"

    @property
    def setting(self) -> str:
        return setting_slug(self.config)

    @property
    def key(self) -> str:
        h = content_hash([self.eval.n_episodes, self.eval.seed, dataclasses.asdict(self.references), FORMAT_VERSION])
        return f"references/{self.setting}/{h}.json"

    def aebs_config(self) -> AeBSConfig:
        return AeBSConfig.from_dict(self.config)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "config": self.config,
            "eval": dataclasses.asdict(self.eval),
            "references": dataclasses.asdict(self.references),
            "format_version": FORMAT_VERSION,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ReferenceSpec:
        return cls(
            config=dict(data["config"]),
            eval=EvalSettings(**data["eval"]),
            references=ReferenceSettings(**data["references"]),
        )


Job = TrainSpec | ReferenceSpec


def job_from_dict(data: Mapping[str, Any]) -> Job:
    """Inverse of ``job.to_dict()`` for both kinds."""
    return TrainSpec.from_dict(data) if data["kind"] == "train" else ReferenceSpec.from_dict(data)


def job_cost(job: Job) -> int:
    """A rough relative cost (for scheduling the longest jobs first and for progress bars)."""
    if isinstance(job, TrainSpec):
        return int(job.timesteps)
    return 1
