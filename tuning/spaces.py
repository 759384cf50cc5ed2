"""Search spaces of the tuning studies, one per algorithm.

A trial's parameters are the algorithm's scalar constructor keywords, under their constructor names, so that
``study.best_params`` is usable as it is: ``VDNDDPG("MlpPolicy", env, **study.best_params)`` builds the tuned model.
A space is a list of :class:`Param` (what Optuna samples); :meth:`SearchSpace.sample` lays the sampled values and
the pinned ones (``--params``) over the algorithm's ``default`` preset, and records every other scalar keyword of
the result as a one-value parameter, so that ``best_params`` holds the whole set, not only what was sampled.

What every off-policy space samples (``COMMON``):

===================  ==========================================  =================================================
parameter            range                                       note
===================  ==========================================  =================================================
``learning_rate``    log-uniform [1e-5, 1e-2]                    actor and critic
``tau``              log-uniform [1e-3, 0.5] (0.5: Table 2)
``gamma``            {0.9, 0.95, 0.98, 0.99}
``batch_size``       {64, 128, 256}
``learning_starts``  {100, 500, 1000}
``train_freq``       {1, 2, 4, 8}
``gradient_steps``   log-uniform integer in [1, ``train_freq``]  ``gradient_steps / train_freq`` is the trial's
                                                                 ``utd_ratio`` user attribute
===================  ==========================================  =================================================

plus, per algorithm: ``action_noise_sigma`` (log-uniform [0.02, 0.5], all but SAC); ``epsilon``
{0, 0.05, 0.1, 0.2} (the paper's epsilon-greedy, HCMIX/QMIX/VDN-DDPG); ``policy_delay`` {1, 2} and
``target_policy_noise`` {0.1, 0.2, 0.3} (TD3); ``ent_coef`` {"auto", "0.1", "0.01", "0.001"} (SAC; the strings are
SAC's own spelling of a fixed coefficient). IPPO (on-policy) samples its own :data:`PPO_SPACE` instead: the rate,
``n_steps``, ``batch_size``, ``n_epochs``, ``gamma``, ``gae_lambda``, ``clip_range``, ``ent_coef`` and
``max_grad_norm``.

Not sampled: ``policy_kwargs`` (network widths, mixer and hypergraph sizes). Optuna's parameters are scalars and a
constructor takes these nested in one dict, so no parameter can hold them and stay a constructor keyword: the
architecture is the base preset's (``[64, 64]``), or pinned per study with ``--params policy_kwargs=...``; compare
architectures with one study each (docs/TUNING.md). The replay buffer is the default preset's 100,000 transitions:
a trial of a few thousand steps cannot tell buffer sizes apart.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import optuna

from sb3_hcmix.presets import merge_hyperparams


@dataclass(frozen=True)
class Param:
    """One sampled hyperparameter.

    Attributes:
        name: the Optuna parameter name.
        kind: ``"float"``, ``"int"`` or ``"categorical"``.
        low, high: bounds of ``float``/``int`` parameters.
        log: log-uniform sampling (``float``/``int``).
        choices: the values of a ``categorical`` parameter.
        high_param: an ``int`` parameter whose upper bound is the value of this earlier parameter (``high`` is then
            the largest it can be), e.g. ``gradient_steps`` up to ``train_freq``.
    """

    name: str
    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()
    high_param: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int", "categorical"):
            raise ValueError(f"Param.kind must be 'float', 'int' or 'categorical', got {self.kind!r}")
        if self.kind == "categorical":
            if not self.choices:
                raise ValueError(f"categorical parameter {self.name!r} needs choices")
        elif self.low is None or self.high is None or not self.low <= self.high:
            raise ValueError(f"parameter {self.name!r} needs low <= high, got {self.low!r}, {self.high!r}")

    def suggest(self, trial: optuna.Trial, values: Mapping[str, Any] | None = None) -> Any:
        """Sample the parameter; ``values``: the parameters sampled (or pinned) before it."""
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        if self.kind == "int":
            high = int(self.high)
            if self.high_param is not None:
                high = max(int(self.low), min(high, int((values or {})[self.high_param])))
            return trial.suggest_int(self.name, int(self.low), high, log=self.log)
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
        if self.high_param is not None:
            return f"{self.name} in [{self.low:g}, {self.high_param}]{' (log)' if self.log else ''}"
        return f"{self.name} in [{self.low:g}, {self.high:g}]{' (log)' if self.log else ''}"


COMMON: tuple[Param, ...] = (
    Param("learning_rate", "float", 1e-5, 1e-2, log=True),
    Param("tau", "float", 1e-3, 0.5, log=True),
    Param("gamma", "categorical", choices=(0.9, 0.95, 0.98, 0.99)),
    Param("batch_size", "categorical", choices=(64, 128, 256)),
    Param("learning_starts", "categorical", choices=(100, 500, 1000)),
    Param("train_freq", "categorical", choices=(1, 2, 4, 8)),
    Param("gradient_steps", "int", 1, 8, log=True, high_param="train_freq"),
)
NOISE = Param("action_noise_sigma", "float", 0.02, 0.5, log=True)
EPSILON = Param("epsilon", "categorical", choices=(0.0, 0.05, 0.1, 0.2))
TD3_EXTRA = (
    Param("policy_delay", "categorical", choices=(1, 2)),
    Param("target_policy_noise", "categorical", choices=(0.1, 0.2, 0.3)),
)
#: The rate, target and batch ranges of every many-copies space (around the stabilised defaults).
_COPIES_RATES = (
    Param("learning_rate", "float", 1e-4, 3e-3, log=True),
    Param("tau", "float", 5e-4, 1e-2, log=True),
    Param("gamma", "categorical", choices=(0.95, 0.98, 0.99)),
    Param("batch_size", "categorical", choices=(128, 256)),
)
_COPIES_NOISE = Param("action_noise_sigma", "float", 0.05, 0.3, log=True)
#: Many env copies (``--n-envs``): ``train_freq`` stays the default preset's 1 (one round of updates per step of
#: every copy) and ``gradient_steps`` is the number of updates per round, so it is not capped by ``train_freq``; the
#: ranges surround the stabilised defaults (clipping 0.5, tau 0.001; docs/ALGORITHMS.md), not Table 2's.
COPIES = (
    *_COPIES_RATES,
    Param("gradient_steps", "int", 1, 8, log=True),
    Param("max_grad_norm", "categorical", choices=(0.25, 0.5, 1.0, 2.0)),
    _COPIES_NOISE,
)
SAC_EXTRA = (Param("ent_coef", "categorical", choices=("auto", "0.1", "0.01", "0.001")),)
#: The shared-policy learners (IDDPG, ISAC) on many copies, around the settings that learn there: one vector step
#: holds n_copies x M agent slots, so the updates per vector step range up to 16 (IDDPG learns with 10 at the paper
#: budget, docs/ALGORITHMS.md, "Why IDDPG ends below random"; the off-policy spaces above stop at one). SB3's DDPG
#: and SAC have no gradient-norm clip, so it is not sampled.
SHARED_COPIES = (*_COPIES_RATES, Param("gradient_steps", "int", 1, 16, log=True))
#: IPPO (SB3's PPO, on-policy: no replay, warm-up or target rate), rl-baselines3-zoo's ``sample_ppo_params``
#: narrowed to rollouts that fit an AeBS episode of 50 steps on 1-16 copies of M = 10 agents.
PPO_SPACE = (
    Param("learning_rate", "float", 1e-5, 3e-3, log=True),
    Param("n_steps", "categorical", choices=(25, 50, 100, 200)),
    Param("batch_size", "categorical", choices=(128, 256, 500, 1000)),
    Param("n_epochs", "categorical", choices=(5, 10, 20)),
    Param("gamma", "categorical", choices=(0.9, 0.95, 0.98, 0.99)),
    Param("gae_lambda", "categorical", choices=(0.9, 0.95, 0.98, 1.0)),
    Param("clip_range", "categorical", choices=(0.1, 0.2, 0.3)),
    Param("ent_coef", "categorical", choices=(0.0, 1e-3, 1e-2)),
    Param("max_grad_norm", "categorical", choices=(0.5, 1.0, 2.0)),
)

#: Scalar types an Optuna parameter can hold.
_SCALAR = (bool, int, float, str, type(None))


@dataclass(frozen=True)
class SearchSpace:
    """A named search space and the algorithms it applies to."""

    name: str
    params: tuple[Param, ...]
    algos: tuple[str, ...]

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def check_fixed(self, fixed: Mapping[str, Any] | None) -> dict[str, Any]:
        """Validate ``fixed`` values: names of this space's parameters get checked against their domain.

        Names that are not parameters of the space are passed through to the hyperparameter set unchanged
        (e.g. ``buffer_size``); that lets a user pin anything :func:`~experiments.algorithms.build_model` accepts.
        """
        out: dict[str, Any] = {}
        by_name = {p.name: p for p in self.params}
        for key, value in dict(fixed or {}).items():
            if not isinstance(key, str) or not key:
                raise ValueError(f"fixed hyperparameter names must be non-empty strings, got {key!r}")
            out[key] = by_name[key].check(value) if key in by_name else value
        return out

    def sample(self, trial: optuna.Trial, fixed: Mapping[str, Any] | None = None,
               base: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Sample a preset: ``base`` (the algorithm's ``default`` preset) with the sampled values and ``fixed`` on top.

        ``fixed`` values replace (and are not sampled as) the named parameters; fixed values that are not
        parameters of the space are laid over the result too. Every scalar top-level key of the result that was not
        sampled is recorded as a one-value categorical parameter, so that ``trial.params`` (and
        ``study.best_params``) are the whole set of scalar constructor keywords; nested ones (``policy_kwargs``) are
        only in the returned set (the objective stores it as ``user_attrs["hyperparams"]``).
        """
        pins = merge_hyperparams({}, self.check_fixed(fixed))  # in the preset reader's spelling
        values: dict[str, Any] = {}
        for p in self.params:
            if p.name in pins:
                values[p.name] = pins[p.name]
            else:
                values[p.name] = p.suggest(trial, values)
        hp = merge_hyperparams(merge_hyperparams(base or {}, values), pins)
        for key, value in hp.items():
            if key not in trial.params and isinstance(value, _SCALAR):
                trial.suggest_categorical(key, [value])
        return hp

    def describe(self) -> str:
        return f"{self.name} (for {', '.join(self.algos)}): " + "; ".join(p.describe() for p in self.params)


SEARCH_SPACES: dict[str, SearchSpace] = {
    # hcmix / qmix / vdn sample the same keywords; the names stay apart so that a study names its algorithm's space
    "hcmix": SearchSpace("hcmix", (*COMMON, NOISE, EPSILON), ("hcmix",)),
    "qmix": SearchSpace("qmix", (*COMMON, NOISE, EPSILON), ("qmix", "hcmix")),
    "vdn": SearchSpace("vdn", (*COMMON, NOISE, EPSILON), ("vdn", "qmix", "hcmix")),
    "copies": SearchSpace("copies", COPIES, ("hcmix", "qmix", "vdn")),
    "iddpg": SearchSpace("iddpg", (*COMMON, NOISE), ("iddpg",)),
    "ippo": SearchSpace("ippo", PPO_SPACE, ("ippo",)),
    "ddpg": SearchSpace("ddpg", (*COMMON, NOISE), ("ddpg", "td3")),
    "td3": SearchSpace("td3", (*COMMON, NOISE, *TD3_EXTRA), ("td3",)),
    "sac": SearchSpace("sac", (*COMMON, *SAC_EXTRA), ("sac",)),
    "isac": SearchSpace("isac", (*COMMON, *SAC_EXTRA), ("isac",)),
    "iddpg-copies": SearchSpace("iddpg-copies", (*SHARED_COPIES, _COPIES_NOISE), ("iddpg",)),
    "isac-copies": SearchSpace("isac-copies", (*SHARED_COPIES, *SAC_EXTRA), ("isac",)),
}


def get_space(algo: str, space: str | None = None) -> SearchSpace:
    """The search space named ``space`` (default: the algorithm's own), checked to apply to ``algo``.

    Raises:
        ValueError: for an unknown algorithm or space, or a space that does not apply to ``algo``.
    """
    algos = sorted({a for sp in SEARCH_SPACES.values() for a in sp.algos})
    if algo not in algos:
        raise ValueError(f"algo must be one of {algos}, got {algo!r}")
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
