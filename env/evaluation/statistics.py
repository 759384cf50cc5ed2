"""Means with Student-t intervals and rliable's interquartile mean with a bootstrap interval, for every table.

``mean_confidence_interval`` uses Student's t with n - 1 degrees of freedom. docs/MODEL.md asks for means over
>= 5 training seeds; pool the per-seed means (:func:`mean_confidence_interval` of them) for that level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats


# ============================================================================================== statistics
@dataclass(frozen=True)
class MetricSummary:
    """Mean and two-sided confidence interval (Student's t) of a sample."""

    mean: float
    std: float  #: sample standard deviation (ddof = 1); NaN for n < 2
    half_width: float  #: t_{(1+confidence)/2, n-1} * std / sqrt(n); NaN for n < 2
    low: float
    high: float
    n: int
    confidence: float

    def __str__(self) -> str:
        return f"{self.mean:.4g} ± {self.half_width:.2g} ({self.confidence:.0%} CI, n={self.n})"


def _sample(values: Any, confidence: float) -> np.ndarray:
    """``values`` as a flat float array of at least one number, after checking ``confidence`` is in (0, 1)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("values must hold at least one number")
    return x


def mean_confidence_interval(values: Any, confidence: float = 0.95) -> MetricSummary:
    """Mean of ``values`` and its ``confidence`` interval from the t-distribution with n - 1 degrees of freedom.

    Args:
        values: 1-D sample (any array-like of numbers, n >= 1). NaNs propagate (the result is NaN).
        confidence: in (0, 1), default 0.95.

    Returns:
        :class:`MetricSummary`; with a single value the interval is undefined (NaN half-width).
    """
    x = _sample(values, confidence)
    n = int(x.size)
    mean = float(x.mean())
    if n < 2:
        std = half = math.nan
    else:
        std = float(x.std(ddof=1))
        half = float(stats.t.ppf(0.5 + confidence / 2.0, df=n - 1) * std / math.sqrt(n))
    return MetricSummary(mean, std, half, mean - half, mean + half, n, confidence)


@dataclass(frozen=True)
class IQMSummary:
    """Interquartile mean of a sample and its percentile-bootstrap confidence interval (rliable's protocol, one task)."""

    iqm: float
    low: float
    high: float
    n: int
    confidence: float

    def __str__(self) -> str:
        return f"IQM {self.iqm:.4g} [{self.low:.3g}, {self.high:.3g}] ({self.confidence:.0%} bootstrap CI, n={self.n})"


def iqm_bootstrap_interval(values: Any, confidence: float = 0.95, n_resamples: int = 10_000,
                           seed: int = 0) -> IQMSummary:
    """Interquartile mean (the mean of the middle 50%, ``scipy.stats.trim_mean(x, 0.25)``) and its bootstrap interval.

    Agarwal et al. (2021, rliable) recommend the IQM over seeds: unlike the mean it is not moved by one collapsed or one
    lucky run, and unlike the median it still uses half of the runs. The interval resamples the seeds with replacement
    ``n_resamples`` times (percentile method, a fixed ``seed`` so a table is reproducible). With 5 seeds the IQM is the
    mean of the middle 3 values, and the interval is coarse: read it next to the t-interval of the mean.

    Args:
        values: 1-D sample (n >= 1 numbers, finite).
        confidence: in (0, 1), default 0.95.
        n_resamples: bootstrap resamples (>= 100).
        seed: seed of the resampling.

    Returns:
        :class:`IQMSummary`; with a single value the interval is that value.
    """
    x = _sample(values, confidence)
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 100:
        raise ValueError(f"n_resamples must be an int >= 100, got {n_resamples!r}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"values must be finite, got {x.tolist()!r}")
    x = np.sort(x)  # the interval must not depend on the order the seeds are listed in
    iqm = float(stats.trim_mean(x, 0.25))
    if x.size < 2:
        return IQMSummary(iqm, iqm, iqm, 1, confidence)
    rng = np.random.default_rng(seed)
    resampled = stats.trim_mean(x[rng.integers(0, x.size, size=(n_resamples, x.size))], 0.25, axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(resampled, [alpha, 1.0 - alpha])
    return IQMSummary(iqm, float(low), float(high), int(x.size), confidence)
