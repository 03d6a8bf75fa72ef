"""Public metrics of a configuration: the cells, the time cost H_t (eq. 3), response times.

These take a scenario, robot positions and a time, and evaluate on the scenario's grid (or on
``resolution=`` cells per side), independently of any env. With obstacles or a non-convex area
arrival times are free-space shortest paths (:func:`~tocc_env.geodesic.geodesic_partition`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tocc_env._validation import check_positions
from tocc_env.geodesic import geodesic_partition
from tocc_env.partition import CellStats, partition
from tocc_env.scenario import Scenario


def _partition(scenario: Scenario, positions: np.ndarray, t: float, resolution: int | None,
               mean_time: bool = False) -> CellStats:
    """The partition at ``t`` on the scenario's grid or on ``resolution`` cells per side."""
    if resolution is not None and resolution != scenario.resolution:
        if (isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer))
                or resolution < 2):
            raise ValueError(f"resolution must be an integer >= 2 (grid cells per side), got "
                             f"{resolution!r}")
        scenario = scenario.replace(resolution=int(resolution))
    pos = check_positions(positions, scenario)
    density = scenario.risk.grid(float(t))
    if scenario.geodesic:
        return geodesic_partition(pos, scenario.speeds_array, density, scenario.free_space,
                                  mean_time=mean_time)
    return partition(pos, scenario.speeds_array, density, scenario.side, mean_time=mean_time)


def cells(scenario: Scenario, positions: np.ndarray, t: float, *,
          resolution: int | None = None) -> CellStats:
    """The generalized Voronoi cells at time ``t``: mass, centroid, cost, neighbors (and labels;
    with obstacles also ``gradient``, ∂H_t/∂p_i)."""
    return _partition(scenario, positions, t, resolution)


def time_cost(scenario: Scenario, positions: np.ndarray, t: float, *,
              resolution: int | None = None) -> float:
    """H_t = Σ_i ∫_{V_i} (‖p_i − q‖ / v_i)² ψ(q, t) dq (eq. 3)."""
    return cells(scenario, positions, t, resolution=resolution).time_cost


@dataclass(frozen=True)
class ResponseTime:
    """Response time to an accident drawn from ψ, answered by the first robot to get there.

    ``mean`` = E[T] = (1/M) Σ_i ∫_{V_i} t_i ψ dq, ``rms`` = sqrt(H_t / M), s, with t_i(q) =
    ‖p_i − q‖/v_i (the free-space path length over v_i where obstacles bend it).
    """

    mean: float
    rms: float


def response_time(scenario: Scenario, positions: np.ndarray, t: float, *,
                  resolution: int | None = None) -> ResponseTime:
    """E[T] and the RMS response time of the configuration (the quantities phase 1 optimizes)."""
    st = _partition(scenario, positions, t, resolution, mean_time=True)
    m = st.total_mass
    if not m > 0:
        raise ValueError("the risk density has zero mass at this time: response time is undefined")
    return ResponseTime(mean=float(st.mean_time.sum() / m), rms=float(np.sqrt(st.time_cost / m)))
