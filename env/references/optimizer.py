"""The optimized reference (docs/MODEL.md §5, §10): a multi-start local search over the layouts, the upper bound.

It gets its speed from the batched physics: moving one AeBS only changes its row of the received-power matrix R (M, U),
so all candidate positions of a move are scored at once on (C, U) arrays (:class:`_MoveEvaluator`), reproducing the
association / SINR / resource-share / capacity math of :func:`env.physics.evaluate_deployment` exactly (to rounding).

Over 500 lines (~570): the move evaluator (the batched physics of one move) and the search that uses it are one job;
split apart, each half would be read only with the other. :func:`optimize_layout` is ~120 lines, 40 of them its
docstring and argument checks: the multi-start search is one loop over starts and moves.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from env import qos
from env.config import AeBSConfig
from env.physics import evaluate_deployment, propulsion_power, received_power_w
from env.references.kmeans import _separate, kmeans_layout, kmeans_snapped_layout
from env.references.random_layouts import random_layout
from env.references.validation import RngLike, _as_rng, _check_config, _check_points, _check_tx

#: A move must improve EE by this relative amount; guards against cycling on rounding noise.
_REL_IMPROVEMENT = 1e-12
#: Side of the regular grid of candidate sites of the site-swap move (docs/MODEL.md §5: 21 x 21 = 441 points).
_GRID_SIDE = 21
#: Pattern-search steps (m): 50 m halved down to >= 3 m (50, 25, 12.5, 6.25, 3.125).
_PATTERN_STEP_START_M = 50.0
_PATTERN_STEP_MIN_M = 3.0
#: Unit vectors of the 8 pattern-search directions (axes and diagonals).
_DIRECTIONS = np.array(
    [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]]
)
_DIRECTIONS /= np.linalg.norm(_DIRECTIONS, axis=1, keepdims=True)
#: Starts of optimize_layout from fresh layouts (k-means, random, UE subsets) before the kicks of the incumbent.
_N_DIVERSE_STARTS = 8
#: Most AeBSs one kick relocates.
_MAX_KICK = 3
#: Cap on the swap / pattern rounds of one start; each round strictly improves EE, this only bounds the worst case.
_MAX_ROUNDS = 50


# ============================================================================================== fast move evaluator
class _MoveEvaluator:
    """Hover EE of every layout that differs from a base layout in the position of ONE AeBS.

    For candidate c (AeBS k_c moved, new received-power row r_c of shape (U,)) only the statistics of the
    *other* AeBSs are needed: their strongest power per UE (and its index, lowest on ties as in argmax), the
    sum of their powers and their UE counts. Those are precomputed once per base layout for every k, so a
    batch of C candidates costs O(C U) (+ O(C M U) matmuls when idle AeBSs are silent), instead of the
    O(C M U) of building C full layouts. The math after that is that of ``env.physics._evaluate``:
    association argmax R, SINR = R_serving / (sum R - R_serving + noise), eta from the serving AeBS's load,
    rate = eta (1 - tau/T) B log2(1 + SINR), EE = sum rate / (comm power + M P_hover).
    """

    def __init__(self, ue_xy: np.ndarray, tx_power_w: np.ndarray, config: AeBSConfig, aebs_xy: np.ndarray) -> None:
        self.ue_xy = ue_xy
        self.tx_power_w = tx_power_w
        self.config = config
        self.n_aebs = tx_power_w.shape[0]
        self.noise_w = config.noise_power_w
        self.rate_scale_bps = (1.0 - config.pilot_ratio) * config.bandwidth_hz / math.log(2.0)
        self.hover_power_w = self.n_aebs * float(propulsion_power(0.0, config))
        self.n_evaluations = 0
        self._others = 1.0 - np.eye(self.n_aebs)  # row k sums every AeBS but k
        self.qos = config.objective == "ee_qos"
        self.aebs_xy = np.array(aebs_xy, dtype=np.float64)
        self.rx_w = received_power_w(self.aebs_xy, ue_xy, tx_power_w, config)  # (M, U)
        self._refresh()

    # ------------------------------------------------------------------ base-layout statistics
    def _refresh(self) -> None:
        rx = self.rx_w
        n, n_ues = rx.shape
        cols = np.arange(n_ues)
        best = np.argmax(rx, axis=0)
        best_val = rx[best, cols]
        masked = rx.copy()
        masked[best, cols] = -np.inf
        second = np.argmax(masked, axis=0)
        second_val = masked[second, cols]  # -inf when M == 1: the moved AeBS then serves everybody
        is_best = best[None, :] == np.arange(n)[:, None]  # (M, U): AeBS k is the strongest at u
        # Strongest power among the AeBSs other than k, and its index (argmax over m != k, lowest on ties).
        self._max_other = np.where(is_best, second_val[None, :], best_val[None, :])  # (M, U)
        self._arg_other = np.where(is_best, second[None, :], best[None, :])  # (M, U)
        # AeBS k wins UE u iff row > max_other, or row == max_other and k has the lower index (argmax ties);
        # for the latter, ">= x" is "> nextafter(x, -inf)", so one comparison does both.
        lower = np.arange(n)[:, None] < self._arg_other
        self._capture_threshold = np.where(lower, np.nextafter(self._max_other, -np.inf), self._max_other)
        self._sum_other = self._others @ rx  # (M, U); explicit sum, no total - own cancellation
        flat = (self._arg_other + np.arange(n)[:, None] * n).ravel()
        self._count_other = np.bincount(flat, minlength=n * n).reshape(n, n)  # [k, m]: N_m without AeBS k
        # one-hot (M, U, M) of arg_other: turns per-UE sums into per-AeBS sums with one matmul
        self._onehot_other = (self._arg_other[:, :, None] == np.arange(n)).astype(np.float64)
        self.score = float(self.evaluate(np.array([0]), rx[:1], count=False)[0])  # the search's score (see _score)

    def move(self, k: int, xy: np.ndarray, row_w: np.ndarray) -> None:
        """Make the move (AeBS k to ``xy``, whose received-power row is ``row_w``) part of the base layout."""
        self.aebs_xy[k] = xy
        self.rx_w[k] = row_w
        self._refresh()

    def rows(self, ks: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Received-power rows (C, U) W of AeBS ``ks[c]`` placed at ``xy[c]``."""
        return received_power_w(xy, self.ue_xy, self.tx_power_w[ks], self.config)

    # ------------------------------------------------------------------ scoring
    def metrics(self, ks: np.ndarray, rows_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(capacity_bps, total_power_w, rate shortfall), each (C,), of the layouts "base with AeBS ks[c] given row
        rows_w[c]"; the shortfall (``env.qos.rate_shortfall``) only under ``objective="ee_qos"``, else None."""
        cfg = self.config
        n = self.n_aebs
        n_cand = ks.shape[0]
        cand = np.arange(n_cand)
        max_o = self._max_other[ks]  # (C, U)
        arg_o = self._arg_other[ks]
        captured = rows_w > self._capture_threshold[ks]  # argmax ties -> lowest index, see _refresh
        signal = np.where(captured, rows_w, max_o)
        assoc = np.where(captured, ks[:, None], arg_o)

        counts = self._count_other[ks].copy()  # (C, M)
        lost = np.bincount((arg_o + cand[:, None] * n)[captured], minlength=n_cand * n).reshape(n_cand, n)
        counts -= lost
        counts[cand, ks] = captured.sum(axis=1)

        if cfg.idle_aebs_transmit:
            total = self._sum_other[ks] + rows_w
        else:  # only AeBSs that serve somebody radiate (the moved one included)
            active = (counts > 0).astype(np.float64)
            active_k = active[cand, ks].copy()
            active[cand, ks] = 0.0
            total = active @ self.rx_w + active_k[:, None] * rows_w
        interference = np.maximum(total - signal, 0.0)
        sinr = signal / (interference + self.noise_w)

        n_serving = np.take_along_axis(counts, assoc, axis=1).astype(np.float64)  # >= 1: includes u itself
        if cfg.eta_mode == "corrected":
            eta = np.minimum(1.0, cfg.n_beams / n_serving)
        else:
            eta = np.where(cfg.n_beams <= n_serving, 1.0, cfg.n_beams / n_serving)
        per_ue = eta * np.log1p(sinr)
        capacity = per_ue.sum(axis=1) * self.rate_scale_bps
        shortfall = self._shortfall(per_ue) if self.qos else None

        if cfg.pc_mode == "per_ue":
            comm = counts @ self.tx_power_w
        elif cfg.pc_mode == "active_beams":
            comm = np.minimum(counts, cfg.n_beams) @ self.tx_power_w
        else:  # per_bs
            comm = np.full(n_cand, self.tx_power_w.sum())
        return capacity, comm + self.hover_power_w, shortfall

    def metrics_one(self, k: int, rows_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`metrics` for C candidates that all move the same AeBS ``k`` (the site-swap batch), faster.

        Avoids every (C, U) gather and ``where``: per-AeBS sums over UEs become (C, U) @ (U, M) matmuls, and the
        capacity is regrouped as sum_m eta_m * sum_{u in U_m} log(1 + SINR_u).
        """
        cfg = self.config
        captured = rows_w > self._capture_threshold[k]  # (C, U)
        captured_f = captured.astype(np.float64)
        onehot = self._onehot_other[k]  # (U, M)
        n_captured = captured_f.sum(axis=1)
        counts = self._count_other[k] - captured_f @ onehot  # (C, M), exact small integers in float
        counts[:, k] = n_captured
        signal = np.maximum(rows_w, self._max_other[k])
        if cfg.idle_aebs_transmit:
            total = rows_w + self._sum_other[k]
        else:
            active = (counts > 0).astype(np.float64)
            active_k = active[:, k].copy()
            active[:, k] = 0.0
            total = active @ self.rx_w
            total += active_k[:, None] * rows_w
        total -= signal
        np.maximum(total, 0.0, out=total)  # interference
        total += self.noise_w
        np.divide(signal, total, out=total)  # SINR
        log_rate = np.log1p(total, out=total)
        served_k = (log_rate * captured_f).sum(axis=1)
        per_aebs = (log_rate - log_rate * captured_f) @ onehot  # (C, M): sum of log(1+SINR) over U_m, m != k
        per_aebs[:, k] = served_k
        n_serving = np.maximum(counts, 1.0)  # a 0-count AeBS has a 0 sum anyway
        if cfg.eta_mode == "corrected":
            eta = np.minimum(1.0, cfg.n_beams / n_serving)
        else:
            eta = np.where(cfg.n_beams <= n_serving, 1.0, cfg.n_beams / n_serving)
        capacity = np.einsum("cm,cm->c", eta, per_aebs) * self.rate_scale_bps
        shortfall = None
        if self.qos:  # eta of each UE's server: k's for the captured UEs, their old server's for the others
            eta_ue = captured_f * eta[:, k : k + 1] + (1.0 - captured_f) * (eta @ onehot.T)
            shortfall = self._shortfall(eta_ue * log_rate)

        if cfg.pc_mode == "per_ue":
            comm = counts @ self.tx_power_w
        elif cfg.pc_mode == "active_beams":
            comm = np.minimum(counts, cfg.n_beams) @ self.tx_power_w
        else:  # per_bs
            comm = np.full(rows_w.shape[0], self.tx_power_w.sum())
        return capacity, comm + self.hover_power_w, shortfall

    def _shortfall(self, eta_log_rate: np.ndarray) -> np.ndarray:
        """(C,) rate shortfall (``env.qos.rate_shortfall``) of the per-UE eta * log(1 + SINR) (C, U)."""
        return qos.rate_shortfall(eta_log_rate * self.rate_scale_bps, self.config.min_rate_bps)

    @staticmethod
    def _score(ee: np.ndarray, shortfall: np.ndarray | None) -> np.ndarray:
        """What the search maximises: the hover EE under ``"ee"`` (``shortfall`` None); under ``"ee_qos"``
        feasibility first, then EE: the EE (> 0) of a layout whose every UE meets ``min_rate_bps``, else minus its
        rate shortfall (in (-1, 0)).
        """
        return ee if shortfall is None else np.where(shortfall > 0.0, -shortfall, ee)

    def evaluate_one(self, k: int, rows_w: np.ndarray) -> np.ndarray:
        """Score (:meth:`_score`), shape (C,), of moving AeBS ``k`` to each of the rows ``rows_w`` (C, U)."""
        capacity, power, shortfall = self.metrics_one(k, rows_w)
        self.n_evaluations += rows_w.shape[0]
        return self._score(capacity / power, shortfall)

    def evaluate(self, ks: np.ndarray, rows_w: np.ndarray, count: bool = True) -> np.ndarray:
        """Score (:meth:`_score`), shape (C,), of the candidate moves (see :meth:`metrics`)."""
        capacity, power, shortfall = self.metrics(ks, rows_w)
        if count:
            self.n_evaluations += ks.shape[0]
        return self._score(capacity / power, shortfall)


# ============================================================================================== local search
class _Deadline:
    """When the search stops: a deterministic cap on the layouts scored (``capped``), and a wall-clock safety net
    that remembers whether it ever stopped the search (``hit``: the result then depends on machine load)."""

    def __init__(self, at_s: float, max_evaluations: float = math.inf) -> None:
        self.at_s = at_s
        self.hit = False
        self.max_evaluations = max_evaluations
        self.capped = False
        self._ev: _MoveEvaluator | None = None
        self._done = 0

    def track(self, ev: _MoveEvaluator, done_before: int) -> None:
        """Count ``ev``'s evaluations on top of ``done_before`` (earlier starts) against the cap."""
        self._ev, self._done = ev, done_before

    def expired(self) -> bool:
        if self._ev is not None and self._done + self._ev.n_evaluations >= self.max_evaluations:
            self.capped = True
        if not self.capped and time.perf_counter() > self.at_s:
            self.hit = True
        return self.hit or self.capped


def _improves(score: float, base: float) -> bool:
    """Whether a move's score beats the base layout's by the relative margin (scores are negative only under
    ``"ee_qos"`` before the constraint is met)."""
    if base > 0.0:
        return score > base * (1.0 + _REL_IMPROVEMENT)
    return score > base + _REL_IMPROVEMENT * abs(base)


def _feasible(candidates_xy: np.ndarray, ks: np.ndarray, aebs_xy: np.ndarray, min_sep_m: float) -> np.ndarray:
    """(C,) bool: candidate c keeps AeBS ks[c] >= min_sep_m from every OTHER AeBS."""
    if min_sep_m <= 0.0:
        return np.ones(candidates_xy.shape[0], dtype=bool)
    diff = candidates_xy[:, None, :] - aebs_xy[None, :, :]
    dist2 = np.einsum("cmk,cmk->cm", diff, diff)
    dist2[np.arange(ks.shape[0]), ks] = np.inf  # its own old position does not count
    return np.all(dist2 >= min_sep_m**2, axis=1)


def _site_swap(
    ev: _MoveEvaluator,
    sites_xy: np.ndarray,
    site_rows_w: np.ndarray,
    config: AeBSConfig,
    rng: np.random.Generator,
    deadline: _Deadline,
) -> bool:
    """Move one AeBS at a time (random order) to its best candidate site, until a full pass changes nothing.

    All sites of one AeBS are scored in one batched call. Returns whether EE improved.
    """
    n = ev.n_aebs
    n_sites = sites_xy.shape[0]
    start_ee = ev.score
    for _ in range(_MAX_ROUNDS):
        moved = False
        for k in rng.permutation(n):
            if deadline.expired():
                return ev.score > start_ee
            ks = np.full(n_sites, k)
            ok = np.flatnonzero(_feasible(sites_xy, ks, ev.aebs_xy, config.min_separation_m))
            if ok.size == 0:
                continue
            ee = ev.evaluate_one(int(k), site_rows_w[k, ok])
            best = int(np.argmax(ee))
            if _improves(ee[best], ev.score):
                s = ok[best]
                ev.move(int(k), sites_xy[s], site_rows_w[k, s])
                moved = True
        if not moved:
            break
    return ev.score > start_ee


def _pattern_search(ev: _MoveEvaluator, config: AeBSConfig, deadline: _Deadline) -> bool:
    """Best-improvement compass search: all M x 8 moves of the current step in one batched call.

    The best improving move is taken and the step kept; without one the step is halved, 50 m -> 3.125 m.
    Returns whether EE improved.
    """
    n = ev.n_aebs
    ks = np.repeat(np.arange(n), _DIRECTIONS.shape[0])
    dirs = np.tile(_DIRECTIONS, (n, 1))
    start_ee = ev.score
    step_m = _PATTERN_STEP_START_M
    while step_m >= _PATTERN_STEP_MIN_M and not deadline.expired():
        cand_xy = np.clip(ev.aebs_xy[ks] + step_m * dirs, 0.0, config.area_m)
        ok = np.flatnonzero(_feasible(cand_xy, ks, ev.aebs_xy, config.min_separation_m))
        improved = False
        if ok.size:
            rows_w = ev.rows(ks[ok], cand_xy[ok])
            ee = ev.evaluate(ks[ok], rows_w)
            best = int(np.argmax(ee))
            if _improves(ee[best], ev.score):
                c = ok[best]
                ev.move(int(ks[c]), cand_xy[c], rows_w[best])
                improved = True
        if not improved:
            step_m *= 0.5
    return ev.score > start_ee


def _local_search(
    ev: _MoveEvaluator,
    sites_xy: np.ndarray,
    site_rows_w: np.ndarray,
    config: AeBSConfig,
    rng: np.random.Generator,
    deadline: _Deadline,
) -> None:
    """Site-swap, then pattern search, then site-swap (docs/MODEL.md §5), repeated while the pair still improves."""
    _site_swap(ev, sites_xy, site_rows_w, config, rng, deadline)
    for _ in range(_MAX_ROUNDS):
        if deadline.expired():
            return
        improved = _pattern_search(ev, config, deadline)
        improved = _site_swap(ev, sites_xy, site_rows_w, config, rng, deadline) or improved
        if not improved:
            return


def _candidate_sites(ue_xy: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """Site-swap candidates: every UE position plus a 21 x 21 grid over the area (U + 441 sites)."""
    axis = np.linspace(0.0, config.area_m, _GRID_SIDE)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return np.concatenate([np.clip(ue_xy, 0.0, config.area_m), grid])


# ============================================================================================== optimized reference
@dataclass(frozen=True)
class OptimizationResult:
    """What :func:`optimize_layout` found and what it cost.

    The per-start numbers are the search's score: the hover EE under ``objective="ee"``; under ``"ee_qos"`` the
    EE of a layout that meets ``min_rate_bps`` for every UE, else minus its rate shortfall.
    """

    layout: np.ndarray  #: (M, 2) best layout found, m
    energy_efficiency: float  #: its hover EE, bit/J (re-evaluated with evaluate_deployment)
    n_evaluations: int  #: candidate layouts scored, all starts together
    wall_time_s: float  #: wall-clock time of the whole search, s
    cpu_time_s: float  #: CPU time of this process during the search, s (robust to a busy machine)
    n_starts: int  #: starts completed (== the starts asked for unless the time limit hit)
    timed_out: bool  #: True if the wall-clock safety net time_limit_s stopped the search (result depends on load)
    start_kinds: tuple[str, ...] = field(default_factory=tuple)  #: "kmeans" | "kmeans_snapped" | "random" | ...
    start_initial_ee: tuple[float, ...] = field(default_factory=tuple)  #: score of each start's initial layout
    start_ee: tuple[float, ...] = field(default_factory=tuple)  #: score after each start's local search
    history: tuple[tuple[float, int, float], ...] = field(default_factory=tuple)
    """(elapsed s, evaluations so far, best score so far) after each start."""
    evaluations_capped: bool = False  #: True if max_evaluations stopped the search (deterministic)
    coverage: float = 1.0  #: fraction of UEs of the layout at or above config.min_rate_bps
    rate_shortfall: float = 0.0  #: its mean relative rate shortfall below config.min_rate_bps
    objective_bit_per_j: float = 0.0  #: its configured objective (env.qos.objective_value), bit/J

    @property
    def feasible(self) -> bool:
        """Whether every UE of the layout gets at least ``min_rate_bps`` (what ``"ee_qos"`` asks for first)."""
        return self.rate_shortfall == 0.0


def _start_layout(
    kind: str, ue: np.ndarray, config: AeBSConfig, rng: np.random.Generator, incumbent: np.ndarray | None
) -> np.ndarray:
    """The initial layout of one start of :func:`optimize_layout`."""
    if kind == "kmeans":
        return kmeans_layout(ue, config, rng)
    if kind == "kmeans_snapped":
        return kmeans_snapped_layout(ue, config, rng)
    if kind == "random":
        return random_layout(config, rng)
    if kind == "ue_subset":  # hover above M distinct UEs: the shape of the degenerate optimum (docs/MODEL.md §5)
        idx = rng.choice(ue.shape[0], size=config.n_aebs, replace=ue.shape[0] < config.n_aebs)
        return _separate(ue[idx], config, rng)
    # "kick" (iterated local search): relocate 1-3 AeBSs of the best layout so far, each to a random UE
    # position or a uniform point. Small kicks keep the good part of a local optimum and let the local search
    # re-balance the rest, which beats fresh restarts per unit of time.
    assert incumbent is not None
    xy = incumbent.copy()
    n_kick = int(rng.integers(1, min(_MAX_KICK, config.n_aebs) + 1))
    idx = rng.choice(config.n_aebs, size=n_kick, replace=False)
    to_ue = rng.random(n_kick) < 0.5
    xy[idx] = np.where(
        to_ue[:, None], ue[rng.integers(0, ue.shape[0], size=n_kick)], rng.uniform(0.0, config.area_m, (n_kick, 2))
    )
    return _separate(xy, config, rng)


def _start_kind(i: int, qos_first: bool = False) -> str:
    """Start 0 is k-means, starts 1-7 alternate random layouts and random UE subsets, the rest are kicks. Under
    ``"ee_qos"`` (``qos_first``) start 1 is k-means snapped: it serves every UE on the default scenario, so the
    search climbs from a feasible layout of high EE."""
    if i == 0:
        return "kmeans"
    if i == 1 and qos_first:
        return "kmeans_snapped"
    if i < _N_DIVERSE_STARTS:
        return "random" if i % 2 == 1 else "ue_subset"
    return "kick"


#: Default wall-clock safety net of one optimizer run, s: far above what the budgets used here take (the paper
#: preset's 8 starts ~10 s at M = 10), so that it binds only on a machine that is stalled, and says so.
OPTIMIZER_TIME_LIMIT_S = 600.0


def optimize_layout(
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    rng: RngLike,
    n_starts: int = 128,
    time_limit_s: float | None = OPTIMIZER_TIME_LIMIT_S,
    max_evaluations: int | None = None,
) -> OptimizationResult:
    """Multi-start local search for the hover-EE-maximising layout: the upper-bound reference of docs/MODEL.md §5.

    Starts (``n_starts`` of them): start 0 from k-means, starts 1-7 alternately from uniform random layouts and
    from random subsets of M UE positions (the spec's 8 starts), every further start from a *kick* of the best
    layout so far (1-3 AeBSs relocated to random UE positions / uniform points: iterated local search).
    Each start runs site-swap (move one AeBS at a time to the best of the U UE positions + a 21 x 21 grid,
    all candidates scored in one batched call), then an 8-direction pattern search (step 50 m halved to
    3.125 m, all M x 8 moves in one batched call), then site-swap again; pattern + swap repeat while they
    still improve. Every move keeps all AeBSs inside the area and >= ``min_separation_m`` apart. The result is
    a lower bound on the true optimum (a local search).

    Under ``config.objective == "ee_qos"`` it solves the constrained problem (docs/MODEL.md §10): maximise the hover
    EE subject to every UE getting at least ``min_rate_bps``. A move is accepted if it lowers the rate shortfall
    of an infeasible layout, or raises the EE of a feasible one while keeping it feasible; start 1 is k-means
    snapped. The result reports the coverage it reached and whether it is ``feasible``.

    Args:
        ue_xy: (U, 2) UE positions, m.
        tx_power_w: (M,) transmit powers, W (M = config.n_aebs).
        config: model parameters (scenario, N_b, ...); the objective is Eq. (12) at V = 0.
        rng: numpy Generator (or int seed / None) driving the start layouts and the move order.
        n_starts: number of starts, i.e. of local searches (int >= 1). ``n_starts=8`` is the spec's best-of-8
            (~3.85x random on the §5 urban setting, < 1 s); the default 128 (8 starts + 120 kicks) reaches
            ~4.1x random in ~7 s of CPU on one core (see benchmarks/bench_references.py); doubling it
            gains < 1 %.
        time_limit_s: wall-clock safety net in s (finite > 0), or None for none. The work is fixed, not the time
            (``n_starts`` starts, ``max_evaluations``), so the result is the same for the same ``rng`` on any
            machine; only if this net binds does it depend on machine load (``timed_out`` then says so). Checked
            between moves: the search stops within one batched move of it with the best layout so far.
        max_evaluations: deterministic cap on the candidate layouts scored, all starts together (int >= 1), or
            None for none; checked where the time limit is (``evaluations_capped``).

    Returns:
        :class:`OptimizationResult`.

    Raises:
        ValueError: on bad shapes / non-finite inputs (naming the parameter), or a bad ``n_starts`` /
            ``time_limit_s``.
    """
    cfg = _check_config(config)
    ue = _check_points("ue_xy", ue_xy)
    tx = _check_tx(tx_power_w, cfg)
    if isinstance(n_starts, bool) or not isinstance(n_starts, (int, np.integer)) or n_starts < 1:
        raise ValueError(f"n_starts must be an int >= 1, got {n_starts!r}")
    if time_limit_s is not None and (
        isinstance(time_limit_s, bool)
        or not isinstance(time_limit_s, (int, float, np.floating, np.integer))
        or not math.isfinite(time_limit_s)
        or time_limit_s <= 0
    ):
        raise ValueError(f"time_limit_s must be a finite number > 0 (seconds) or None, got {time_limit_s!r}")
    if max_evaluations is not None and (
        isinstance(max_evaluations, bool) or not isinstance(max_evaluations, (int, np.integer)) or max_evaluations < 1
    ):
        raise ValueError(f"max_evaluations must be an int >= 1 or None, got {max_evaluations!r}")
    gen = _as_rng(rng)

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    deadline = _Deadline(t0 + time_limit_s if time_limit_s is not None else math.inf,
                         math.inf if max_evaluations is None else int(max_evaluations))
    sites_xy = _candidate_sites(ue, cfg)
    # Received-power rows of every AeBS (its own P_m) at every site, computed once: (M, S, U).
    site_rows_w = received_power_w(
        np.broadcast_to(sites_xy, (cfg.n_aebs,) + sites_xy.shape), ue, np.repeat(tx[:, None], len(sites_xy), 1), cfg
    )

    best_xy: np.ndarray | None = None
    best_ee = -math.inf
    n_evals = 0
    kinds: list[str] = []
    initial_ees: list[float] = []
    final_ees: list[float] = []
    history: list[tuple[float, int, float]] = []
    for i in range(int(n_starts)):
        if i > 0 and deadline.expired():
            break
        kind = _start_kind(i, cfg.objective == "ee_qos")
        ev = _MoveEvaluator(ue, tx, cfg, _start_layout(kind, ue, cfg, gen, best_xy))
        deadline.track(ev, n_evals + 1)
        initial_ees.append(ev.score)
        _local_search(ev, sites_xy, site_rows_w, cfg, gen, deadline)
        n_evals += ev.n_evaluations + 1  # + the start layout itself
        kinds.append(kind)
        final_ees.append(ev.score)
        if ev.score > best_ee:
            best_ee, best_xy = ev.score, ev.aebs_xy.copy()
        history.append((time.perf_counter() - t0, n_evals, best_ee))

    assert best_xy is not None
    # Report the reference physics' number, not the fast evaluator's (they agree to rounding).
    final = evaluate_deployment(best_xy, ue, tx, cfg)
    return OptimizationResult(
        layout=best_xy,
        energy_efficiency=float(final.energy_efficiency),
        n_evaluations=n_evals,
        wall_time_s=time.perf_counter() - t0,
        cpu_time_s=time.process_time() - cpu0,
        n_starts=len(final_ees),
        timed_out=deadline.hit,
        start_kinds=tuple(kinds),
        start_initial_ee=tuple(initial_ees),
        start_ee=tuple(final_ees),
        history=tuple(history),
        evaluations_capped=deadline.capped,
        coverage=float(final.coverage),
        rate_shortfall=float(final.rate_shortfall),
        objective_bit_per_j=float(qos.objective_value(final.energy_efficiency, final.rate_shortfall, cfg)),
    )


def optimized_layout(
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    rng: RngLike,
    n_starts: int = 128,
    time_limit_s: float | None = OPTIMIZER_TIME_LIMIT_S,
) -> np.ndarray:
    """The layout (M, 2) of :func:`optimize_layout` (same arguments); use that function for EE and cost."""
    return optimize_layout(ue_xy, tx_power_w, config, rng, n_starts=n_starts, time_limit_s=time_limit_s).layout
