"""Search spaces of the tuning studies, one per algorithm.

A space is a list of :class:`Param` (what Optuna samples) plus a builder that turns the sampled values into a
hyperparameter set in the format of :func:`sb3_hcmix.algorithms.build_model` (SB3 keyword arguments plus
``net_arch``, ``noise_std`` and ``policy_kwargs``).

What every off-policy space samples (``COMMON``):

===================  =========================================  ==================================================
parameter            range                                      goes to
===================  =========================================  ==================================================
``learning_rate``    log-uniform [1e-5, 1e-2]                   ``learning_rate`` (actor and critic)
``tau``              log-uniform [1e-3, 0.5] (0.5: Table 2)     ``tau``
``gamma``            {0.9, 0.95, 0.98, 0.99}                    ``gamma``
``batch_size``       {64, 128, 256}                             ``batch_size``
``learning_starts``  {100, 500, 1000}                           ``learning_starts``
``net_width``        {64, 128, 256}                             ``net_arch = [w, w]``
``train_freq``       {1, 2, 4, 8}                               ``train_freq``
``utd_ratio``        {0.25, 0.5, 1.0}                           ``gradient_steps = max(1, round(train_freq * r))``
===================  =========================================  ==================================================

plus, per algorithm: ``noise_std`` (log-uniform [0.02, 0.5], all but SAC); ``epsilon`` {0, 0.05, 0.1, 0.2} (the
paper's epsilon-greedy, HCMIX/QMIX/VDN-DDPG); ``mixer_embed_dim`` {16, 32, 64} and ``hypernet_embed``
{32, 64, 128} (QMIX and HCMIX mixers); ``hgcn_n_edges`` {4, 8, 16, 32, 64} and ``hgcn_self_loops`` {False, True}
(HCMIX); ``policy_delay`` {1, 2} and ``target_policy_noise`` {0.1, 0.2, 0.3} (TD3); ``ent_coef``
{auto, 0.1, 0.01, 0.001} (SAC).

The replay buffer is fixed at 100,000 transitions: a trial of a few thousand steps cannot tell buffer sizes apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import optuna

from sb3_hcmix.algorithms import ALGOS, check_algo

#: Replay buffer size of every tuned set (not tuned, see the module docstring).
BUFFER_SIZE = 100_000


@dataclass(frozen=True)
class Param:
    """One sampled hyperparameter.

    Attributes:
        name: the Optuna parameter name.
        kind: ``"float"``, ``"int"`` or ``"categorical"``.
        low, high: bounds of ``float``/``int`` parameters.
        log: log-uniform sampling (``float``/``int``).
        choices: the values of a ``categorical`` parameter.
    """

    name: str
    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int", "categorical"):
            raise ValueError(f"Param.kind must be 'float', 'int' or 'categorical', got {self.kind!r}")
        if self.kind == "categorical":
            if not self.choices:
                raise ValueError(f"categorical parameter {self.name!r} needs choices")
        elif self.low is None or self.high is None or not self.low <= self.high:
            raise ValueError(f"parameter {self.name!r} needs low <= high, got {self.low!r}, {self.high!r}")

    def suggest(self, trial: optuna.Trial) -> Any:
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_categorical(self.name, list(self.choices))

    def check(self, value: Any) -> Any:
        """Validate a fixed value (``--set name=value``) against the parameter's domain; return it."""
        if self.kind == "categorical":
            # a pinned value may lie outside the sampled choices, but must have their type
            if value in self.choices:
                return value
            if all(isinstance(c, bool) for c in self.choices):
                if not isinstance(value, bool):
                    raise ValueError(f"{self.name} must be true or false, got {value!r}")
                return value
            if all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in self.choices):
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ValueError(f"{self.name} must be a finite number (sampled from {list(self.choices)}), "
                                     f"got {value!r}")
                return value
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                return str(value)
            if not isinstance(value, str):
                raise ValueError(f"{self.name} must be one of {list(self.choices)} or a string, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{self.name} must be a finite number, got {value!r}")
        if self.kind == "int":
            if int(value) != value:
                raise ValueError(f"{self.name} must be an integer, got {value!r}")
            return int(value)
        return float(value)

    def describe(self) -> str:
        if self.kind == "categorical":
            return f"{self.name} in {list(self.choices)}"
        return f"{self.name} in [{self.low:g}, {self.high:g}]{' (log)' if self.log else ''}"


COMMON: tuple[Param, ...] = (
    Param("learning_rate", "float", 1e-5, 1e-2, log=True),
    Param("tau", "float", 1e-3, 0.5, log=True),
    Param("gamma", "categorical", choices=(0.9, 0.95, 0.98, 0.99)),
    Param("batch_size", "categorical", choices=(64, 128, 256)),
    Param("learning_starts", "categorical", choices=(100, 500, 1000)),
    Param("net_width", "categorical", choices=(64, 128, 256)),
    Param("train_freq", "categorical", choices=(1, 2, 4, 8)),
    Param("utd_ratio", "categorical", choices=(0.25, 0.5, 1.0)),
)
NOISE = Param("noise_std", "float", 0.02, 0.5, log=True)
EPSILON = Param("epsilon", "categorical", choices=(0.0, 0.05, 0.1, 0.2))
MIXER = (
    Param("mixer_embed_dim", "categorical", choices=(16, 32, 64)),
    Param("hypernet_embed", "categorical", choices=(32, 64, 128)),
)
HGCN = (
    Param("hgcn_n_edges", "categorical", choices=(4, 8, 16, 32, 64)),
    Param("hgcn_self_loops", "categorical", choices=(False, True)),
)
TD3_EXTRA = (
    Param("policy_delay", "categorical", choices=(1, 2)),
    Param("target_policy_noise", "categorical", choices=(0.1, 0.2, 0.3)),
)
SAC_EXTRA = (Param("ent_coef", "categorical", choices=("auto", "0.1", "0.01", "0.001")),)

#: Keys of the sampled values that go into ``policy_kwargs`` (HCMIX/QMIX/VDN-DDPG policy arguments).
_POLICY_KWARGS = ("mixer_embed_dim", "hypernet_embed", "hgcn_n_edges", "hgcn_self_loops")


def _build(values: Mapping[str, Any]) -> dict[str, Any]:
    """Sampled values -> a build_model hyperparameter set."""
    v = dict(values)
    hp: dict[str, Any] = {"buffer_size": BUFFER_SIZE}
    for key in ("learning_rate", "tau", "gamma", "batch_size", "learning_starts", "train_freq"):
        if key in v:
            hp[key] = v.pop(key)
    if "utd_ratio" in v:
        hp["gradient_steps"] = max(1, round(hp.get("train_freq", 1) * float(v.pop("utd_ratio"))))
    if "net_width" in v:
        width = int(v.pop("net_width"))
        hp["net_arch"] = [width, width]
    if "noise_std" in v:
        hp["noise_std"] = float(v.pop("noise_std"))
    if "ent_coef" in v:
        ent = v.pop("ent_coef")
        hp["ent_coef"] = ent if ent == "auto" else float(ent)
    policy_kwargs = {k: v.pop(k) for k in _POLICY_KWARGS if k in v}
    if policy_kwargs:
        hp["policy_kwargs"] = policy_kwargs
    hp.update(v)  # epsilon, policy_delay, target_policy_noise, and anything a space adds
    return hp


@dataclass(frozen=True)
class SearchSpace:
    """A named search space and the algorithms it applies to."""

    name: str
    params: tuple[Param, ...]
    algos: tuple[str, ...]
    build: Callable[[Mapping[str, Any]], dict[str, Any]] = _build

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def check_fixed(self, fixed: Mapping[str, Any] | None) -> dict[str, Any]:
        """Validate ``fixed`` values: names of this space's parameters get checked against their domain.

        Names that are not parameters of the space are passed through to the hyperparameter set unchanged
        (e.g. ``buffer_size``); that lets a user pin anything :func:`~sb3_hcmix.algorithms.build_model` accepts.
        """
        out: dict[str, Any] = {}
        by_name = {p.name: p for p in self.params}
        for key, value in dict(fixed or {}).items():
            if not isinstance(key, str) or not key:
                raise ValueError(f"fixed hyperparameter names must be non-empty strings, got {key!r}")
            out[key] = by_name[key].check(value) if key in by_name else value
        return out

    def sample(self, trial: optuna.Trial, fixed: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Sample a hyperparameter set; ``fixed`` values replace (and are not sampled as) the named parameters.

        Fixed values that are not parameters of the space are added to (and override) the built set.
        """
        fixed = self.check_fixed(fixed)
        values = {p.name: (fixed[p.name] if p.name in fixed else p.suggest(trial)) for p in self.params}
        hp = self.build(values)
        from sb3_hcmix.algorithms import merge_hyperparams

        return merge_hyperparams(hp, {k: v for k, v in fixed.items() if k not in self.param_names})

    def describe(self) -> str:
        return f"{self.name} (for {', '.join(self.algos)}): " + "; ".join(p.describe() for p in self.params)


SEARCH_SPACES: dict[str, SearchSpace] = {
    "hcmix": SearchSpace("hcmix", (*COMMON, NOISE, EPSILON, *MIXER, *HGCN), ("hcmix",)),
    "qmix": SearchSpace("qmix", (*COMMON, NOISE, EPSILON, *MIXER), ("qmix", "hcmix")),
    "vdn": SearchSpace("vdn", (*COMMON, NOISE, EPSILON), ("vdn", "qmix", "hcmix")),
    "iddpg": SearchSpace("iddpg", (*COMMON, NOISE), ("iddpg",)),
    "ddpg": SearchSpace("ddpg", (*COMMON, NOISE), ("ddpg", "td3")),
    "td3": SearchSpace("td3", (*COMMON, NOISE, *TD3_EXTRA), ("td3",)),
    "sac": SearchSpace("sac", (*COMMON, *SAC_EXTRA), ("sac",)),
}
assert set(SEARCH_SPACES) >= set(ALGOS)


def get_space(algo: str, space: str | None = None) -> SearchSpace:
    """The search space named ``space`` (default: the algorithm's own), checked to apply to ``algo``.

    Raises:
        ValueError: for an unknown algorithm or space, or a space that does not apply to ``algo``.
    """
    check_algo(algo)
    name = algo if space is None else space
    if name not in SEARCH_SPACES:
        raise ValueError(f"search space must be one of {sorted(SEARCH_SPACES)}, got {name!r}")
    result = SEARCH_SPACES[name]
    if algo not in result.algos:
        raise ValueError(
            f"search space {name!r} applies to {list(result.algos)}, not to algo {algo!r} "
            f"(spaces for {algo!r}: {sorted(s for s, sp in SEARCH_SPACES.items() if algo in sp.algos)})"
        )
    return result


def parse_assignments(items: Sequence[str] | None) -> dict[str, Any]:
    """``["learning_rate=1e-3", "net_arch=[64,64]"]`` -> a dict; values are JSON (bare words stay strings).

    ``KEY:VALUE`` (rl-baselines3-zoo's ``-params`` syntax) is accepted for items without ``=``.
    """
    import json

    out: dict[str, Any] = {}
    for item in items or ():
        if "=" not in item and ":" not in item:
            raise ValueError(f"expected KEY=VALUE (or rl-baselines3-zoo's KEY:VALUE), got {item!r}")
        key, raw = item.split("=" if "=" in item else ":", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"expected KEY=VALUE with a non-empty KEY, got {item!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            lowered = raw.strip().lower()
            value = {"true": True, "false": False, "none": None, "null": None}.get(lowered, raw.strip())
        if value in ("True", "False"):
            value = value == "True"
        out[key] = value
    return out
