"""Reference deployments of docs/MODEL.md §5, §9 and §10: random, k-means, k-means snapped and the optimized bound.

The layouts that frame every deployment result, one module per job:

* :mod:`~env.references.random_layouts`: :func:`random_layout` / :func:`mean_random_ee`, what an untrained policy
  starts from (uniform positions, pairs >= ``min_separation_m`` apart, as at an env reset), and the env's sampling
  rules :func:`sample_ues` and :func:`sample_tx_power`, so that references and env agree on a seed;
* :mod:`~env.references.kmeans`: :func:`kmeans_layout`, the fair, achievable reference (AeBSs at the centroids of
  M UE clusters), and :func:`kmeans_snapped_layout`, each AeBS then moved onto its nearest UE (the first
  heuristic a user writes);
* :mod:`~env.references.optimizer`: :func:`optimized_layout` / :func:`optimize_layout`, the upper bound, a multi-start
  local search that maximises the hover energy efficiency (Eq. (12) with V = 0) of the given UEs and transmit powers,
  or under ``objective="ee_qos"`` serves every UE first;
* :mod:`~env.references.heuristic`: :class:`EnergyAwareController`, which flies instead of teleporting: it assigns
  the AeBSs to a layout's sites by minimum total distance (:func:`assign_sites`) and flies them straight there at the
  speed of least propulsion energy per metre (:func:`min_energy_speed_mps`), then hovers;
* :mod:`~env.references.validation`: the input checks they share.

Every name is importable from here (``from env import references as refs``). Units: m, W, bit/s, bit/J (Mbit/J only
in printed output).
"""

from env.references.heuristic import (
    EnergyAwareController,
    assign_sites,
    hint_sites,
    max_speed_mps,
    min_energy_speed_mps,
    propulsion_energy_per_m,
)
from env.references.kmeans import kmeans_layout, kmeans_snapped_layout
from env.references.optimizer import OPTIMIZER_TIME_LIMIT_S, OptimizationResult, optimize_layout, optimized_layout
from env.references.random_layouts import mean_random_ee, random_layout, random_layouts, sample_tx_power, sample_ues
from env.references.validation import RngLike

__all__ = [
    "EnergyAwareController",
    "OPTIMIZER_TIME_LIMIT_S",
    "OptimizationResult",
    "RngLike",
    "assign_sites",
    "hint_sites",
    "kmeans_layout",
    "kmeans_snapped_layout",
    "max_speed_mps",
    "mean_random_ee",
    "min_energy_speed_mps",
    "optimize_layout",
    "optimized_layout",
    "propulsion_energy_per_m",
    "random_layout",
    "random_layouts",
    "sample_tx_power",
    "sample_ues",
]
