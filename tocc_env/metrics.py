"""Public metrics of a configuration: the cells, the time cost H_t (eq. 3), response times.

These take a scenario, robot positions and a time, and evaluate on the scenario's grid (or on
``resolution=`` cells per side), independently of any env.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tocc_env._validation import check_positions
from tocc_env.partition import CellStats, partition
from tocc_env.risk import RiskField
from tocc_env.scenario import Scenario


def _grid_density(scenario: Scenario, t: float, resolution: int | None) -> np.ndarray:
    if resolution is None or resolution == scenario.resolution:
        return scenario.risk.grid(t)
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) or resolution < 2:
        raise ValueError(f"resolution must be an integer >= 2 (grid cells per side), got {resolution!r}")
    return RiskField(scenario.side, int(resolution), scenario.base_risk, scenario.objects).grid(t)


def cells(scenario: Scenario, positions: np.ndarray, t: float, *,
          resolution: int | None = None) -> CellStats:
    """The generalized Voronoi cells at time ``t``: mass, centroid, cost, neighbors (and labels)."""
    density = _grid_density(scenario, float(t), resolution)
    return partition(check_positions(positions, scenario), scenario.speeds_array, density,
                     scenario.side)


def time_cost(scenario: Scenario, positions: np.ndarray, t: float, *,
              resolution: int | None = None) -> float:
    """H_t = Σ_i ∫_{V_i} (‖p_i − q‖ / v_i)² ψ(q, t) dq (eq. 3)."""
    return cells(scenario, positions, t, resolution=resolution).time_cost


@dataclass(frozen=True)
class ResponseTime:
    """Response time to an accident drawn from ψ, answered by the first robot to get there.

    ``mean`` = E[T] = (1/M) Σ_i ∫_{V_i} ‖p_i − q‖/v_i ψ dq, ``rms`` = sqrt(H_t / M), s.
    """

    mean: float
    rms: float


def response_time(scenario: Scenario, positions: np.ndarray, t: float, *,
                  resolution: int | None = None) -> ResponseTime:
    """E[T] and the RMS response time of the configuration (the quantities phase 1 optimizes)."""
    density = _grid_density(scenario, float(t), resolution)
    st = partition(check_positions(positions, scenario), scenario.speeds_array, density,
                   scenario.side, mean_time=True)
    m = st.total_mass
    if not m > 0:
        raise ValueError("the risk density has zero mass at this time: response time is undefined")
    return ResponseTime(mean=float(st.mean_time.sum() / m), rms=float(np.sqrt(st.time_cost / m)))
