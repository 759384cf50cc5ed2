"""Callbacks for any Stable-Baselines3 algorithm (nothing here knows a particular env).

:class:`EpisodeInfoLogger` logs chosen keys of the envs' per-step ``info`` dicts: their mean over each finished
episode (``rollout/<key>``) and their value at the episode's last step (``rollout/final_<key>``), averaged over the
last ``stats_window_size`` episodes, like SB3's own ``rollout/ep_rew_mean``. The AeBS experiments pass one with the
env's metrics (:func:`experiments.training.aebs_info_logger`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


def _check_keys(keys: Iterable[str], parameter: str) -> tuple[str, ...]:
    if isinstance(keys, str):
        raise TypeError(f"{parameter} must be a sequence of info keys, not one string ({keys!r}): wrap it in a tuple")
    keys = tuple(keys)
    bad = [k for k in keys if not isinstance(k, str) or not k]
    if bad:
        raise TypeError(f"{parameter} must hold non-empty strings, got {bad!r}")
    return keys


class EpisodeInfoLogger(BaseCallback):
    """Log per-episode statistics of ``info`` keys to the algorithm's logger.

    Works with any SB3 algorithm and any number of envs; an info without a key is skipped for that key (an
    episode where a key never appeared adds nothing to its mean). The values are recorded at each step where an
    episode ends, so they appear in the ``dump_logs`` that follows (every ``log_interval`` episodes for off-policy
    algorithms; when several envs end an episode at the same step, SB3 dumps once per env and only the first of
    those rows holds them).

    :param mean_keys: Keys averaged over the steps of each finished episode, logged as ``<prefix><key>``.
    :param final_keys: Keys taken at each episode's last step, logged as ``<prefix>final_<key>``.
    :param stats_window_size: Number of last episodes averaged in each logged value.
    :param prefix: Logger key prefix.
    :param verbose: Verbosity level (unused).
    """

    def __init__(
        self,
        mean_keys: Iterable[str] = (),
        final_keys: Iterable[str] = (),
        stats_window_size: int = 100,
        prefix: str = "rollout/",
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.mean_keys = _check_keys(mean_keys, "mean_keys")
        self.final_keys = _check_keys(final_keys, "final_keys")
        if isinstance(stats_window_size, bool) or not isinstance(stats_window_size, int) or stats_window_size < 1:
            raise ValueError(f"stats_window_size must be a positive int, got {stats_window_size!r}")
        if not isinstance(prefix, str):
            raise TypeError(f"prefix must be a str, got {prefix!r}")
        self.stats_window_size = stats_window_size
        self.prefix = prefix
        #: the last ``stats_window_size`` episode values of each logged key (``<key>`` / ``final_<key>``)
        self.buffers: dict[str, deque] = {}
        self._sums: np.ndarray | None = None  # (n_envs, len(mean_keys)) sums over the episode in progress
        self._counts: np.ndarray | None = None  # (n_envs, len(mean_keys)) steps that reported each key

    def _on_training_start(self) -> None:
        names = [*self.mean_keys, *(f"final_{k}" for k in self.final_keys)]
        for name in names:
            self.buffers.setdefault(name, deque(maxlen=self.stats_window_size))
        # an episode in progress when learn() was called again restarts its sums
        self._sums = None
        self._counts = None

    def _on_step(self) -> bool:
        infos = self.locals.get("infos")
        if not infos:
            return True
        dones = self.locals.get("dones")
        n = len(infos)
        if self._sums is None or self._counts is None or self._sums.shape[0] != n:
            self._sums = np.zeros((n, len(self.mean_keys)))
            self._counts = np.zeros((n, len(self.mean_keys)), dtype=np.int64)
        ended = False
        for idx, info in enumerate(infos):
            for k, key in enumerate(self.mean_keys):
                if key in info:
                    self._sums[idx, k] += float(info[key])
                    self._counts[idx, k] += 1
            if dones is not None and dones[idx]:
                ended = True
                for k, key in enumerate(self.mean_keys):
                    if self._counts[idx, k] > 0:
                        self.buffers[key].append(self._sums[idx, k] / self._counts[idx, k])
                for key in self.final_keys:
                    if key in info:
                        self.buffers[f"final_{key}"].append(float(info[key]))
                self._sums[idx] = 0.0
                self._counts[idx] = 0
        if ended:
            for name, buffer in self.buffers.items():
                if buffer:
                    self.logger.record(f"{self.prefix}{name}", float(np.mean(buffer)))
        return True
