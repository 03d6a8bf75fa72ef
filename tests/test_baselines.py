"""The analytic policies: protocol, gains and bounds, convergence on static and moving densities."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tocc_env
from baselines import (
    POLICIES,
    FixedTimeController,
    GreedyCentroidController,
    LloydController,
    fixed_time_bounds,
    make_policy,
)
from tocc_env import RiskObject, Scenario, metrics, scenarios
from tocc_env.paths import LinearPath
from tocc_env.policy import Policy
from tocc_env.rollout import run_episode

STATIC = (RiskObject(5.0, 10.0, LinearPath((35.0, 60.0), (0.0, 0.0))),
          RiskObject(3.0, 8.0, LinearPath((70.0, 30.0), (0.0, 0.0))))


def _static(**changes) -> Scenario:
    """Three robots, two objects that do not move, a 50² grid: 30 s in 1500 steps."""
    base = Scenario(speeds=(8.0, 10.0, 12.0), objects=STATIC, disturbance=1.0, resolution=50,
                    dt=0.02, horizon=30.0)
    return base.replace(**changes)


def _error(episode) -> np.ndarray:
    """max_i ‖p_i − C_i‖ at every recorded instant."""
    return np.linalg.norm(episode.positions - episode.centroids, axis=-1).max(-1)


def _scenario_for(name: str, **changes) -> Scenario:
    return scenarios.paper(saturate=name != "fixed_time_paper", **changes)


# ---- the protocol -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(POLICIES))
def test_registered_policies_follow_the_protocol(name):
    sc = _scenario_for(name, horizon=0.2)
    policy = make_policy(name, sc)
    assert isinstance(policy, Policy) and policy.control_period == sc.step_period
    env = tocc_env.parallel_env(sc)
    first = run_episode(env, policy, seed=3)
    again = run_episode(env, policy, seed=3)        # reset() forgets the previous episode
    np.testing.assert_array_equal(first.positions, again.positions)
    obs, _ = env.reset(seed=3)
    policy.reset()
    actions = policy(obs)
    assert actions.keys() == obs.keys()
    for agent, a in actions.items():
        assert a.dtype == np.float32 and a.shape == (2,)
        if sc.saturate:
            assert env.action_space(agent).contains(a)


def test_make_policy_rejects_unknown_names_with_a_hint():
    with pytest.raises(ValueError, match="did you mean 'lloyd'"):
        make_policy("loyd", scenarios.paper())


def test_unsaturated_policies_need_an_unsaturated_scenario():
    with pytest.raises(ValueError, match=r"saturate=False"):
        FixedTimeController(scenarios.paper(), mode="paper")
    with pytest.raises(ValueError, match=r"saturate=False"):
        LloydController(scenarios.paper(), saturate=False)


def test_robust_mode_never_exceeds_top_speed_and_paper_mode_does():
    robust = run_episode(tocc_env.parallel_env(scenarios.paper(horizon=2.0)),
                         make_policy("fixed_time", scenarios.paper(horizon=2.0)), seed=4)
    sc = scenarios.paper(saturate=False, horizon=2.0)
    printed = run_episode(tocc_env.parallel_env(sc), make_policy("fixed_time_paper", sc), seed=4)
    speeds = sc.speeds_array
    assert (np.linalg.norm(robust.velocity, axis=-1) / speeds).max() <= 1.0 + 1e-6
    assert (np.linalg.norm(printed.velocity, axis=-1) / speeds).max() > 5.0


def test_dispatched_robots_get_a_zero_action():
    sc = scenarios.paper()
    env = tocc_env.parallel_env(sc)
    obs, _ = env.reset(seed=0)
    obs["robot_1"] = obs["robot_1"].copy()
    obs["robot_1"][env.layout.slices["dispatched"]] = 1.0
    for name in ("fixed_time", "lloyd", "greedy"):
        policy = make_policy(name, sc)
        actions = policy(obs)
        assert not actions["robot_1"].any() and actions["robot_0"].any(), name


def test_missing_observations_are_named():
    sc = scenarios.paper()
    obs, _ = tocc_env.parallel_env(sc).reset(seed=0)
    del obs["robot_2"]
    with pytest.raises(ValueError, match="robot_2"):
        LloydController(sc)(obs)


# ---- gains and bounds ---------------------------------------------------------------------------
@pytest.mark.parametrize("gains, message", [
    ({"alpha1": 1.2}, "alpha1 must lie in \\(0, 1\\)"),
    ({"alpha3": 0.0}, "alpha3 must lie in \\(0, 1\\)"),
    ({"alpha2": 0.9}, "alpha2 must exceed 1"),
    ({"beta1": -0.5}, "beta1 must lie in \\(0, 1\\).*unbounded at s = 0"),
    ({"beta4": 1.0}, "beta4 must exceed 1"),
    ({"k2": 0.0}, "k2 must be positive"),
    ({"b3": -0.1}, "b3 must be positive"),
    ({"rho": -1.0}, "rho must be positive"),
    ({"k1": float("nan")}, "k1 must be a finite number"),
    ({"kappa": 1.0}, "unknown fixed-time gain key 'kappa'"),
])
def test_invalid_gains_are_rejected_by_name(gains, message):
    with pytest.raises(ValueError, match=message):
        FixedTimeController(scenarios.paper(), **gains)
    with pytest.raises(ValueError, match=message):
        fixed_time_bounds(**gains)


def test_invalid_controller_options_are_rejected():
    sc = scenarios.paper()
    with pytest.raises(ValueError, match="mode must be one of"):
        FixedTimeController(sc, mode="fast")
    with pytest.raises(ValueError, match="belong to mode='robust'"):
        FixedTimeController(sc.replace(saturate=False), mode="paper", boundary_layer=0.05)
    with pytest.raises(ValueError, match="filter_tau must be a positive number"):
        FixedTimeController(sc, filter_tau=0.0)
    with pytest.raises(ValueError, match="k \\(the Lloyd gain"):
        LloydController(sc, k=-1.0)
    with pytest.raises(ValueError, match="must exceed v_max"):
        GreedyCentroidController(sc, radius=0.01)


def test_bounds_of_the_papers_gains():
    t1, t2 = fixed_time_bounds()
    assert t1 == pytest.approx(15.4276, abs=1e-3) and t2 == pytest.approx(45.7575, abs=1e-3)
    assert FixedTimeController(scenarios.paper()).bounds == (t1, t2)


def test_bounds_follow_the_corrected_formula_and_the_slower_axis():
    def reach(a, b, low, high):   # 1/(2^p a (1−p)) + 1/(2^q b (q−1)), p, q = (β+1)/2
        p, q = (low + 1) / 2, (high + 1) / 2
        return 1 / (2**p * a * (1 - p)) + 1 / (2**q * b * (q - 1))

    # A slow y guide (k3): T2 comes from the y axis.
    t1, t2 = fixed_time_bounds(b1=0.5, b2=0.3, beta1=0.4, beta2=3.0, k1=0.3, k2=0.1,
                               alpha1=0.6, alpha2=1.5, k3=0.05)
    assert t1 == pytest.approx(reach(0.5, 0.3, 0.4, 3.0), rel=1e-12)
    assert t2 == pytest.approx(t1 + reach(0.05, 0.1, 0.6, 1.5), rel=1e-12)


@pytest.mark.parametrize("a, b, low, high", [(0.2, 0.2, 0.5, 2.0), (0.2, 0.2, 0.8, 2.0),
                                             (1.0, 0.05, 0.3, 1.4)])
def test_bound_holds_for_the_reaching_law_from_any_start(a, b, low, high):
    # ẋ = −a|x|^low − b|x|^high from x(0) = X reaches 0 after ∫_0^X dx / (a x^low + b x^high),
    # which must stay below the bound however large X is (and not far below: Lyapunov bounds
    # are conservative, here by up to 2×).
    x = np.logspace(-12, 12, 200_001)
    f = 1.0 / (a * x**low + b * x**high)
    exact = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(x))) + x[0] ** (1 - low) / (a * (1 - low))
    bound = fixed_time_bounds(b1=a, b2=b, beta1=low, beta2=high).T1
    assert 0.25 * bound < exact < bound


# ---- convergence --------------------------------------------------------------------------------
@pytest.mark.parametrize("mode, options", [("paper", {}), ("robust", {}),
                                           ("robust", {"boundary_layer": 0.05})])
def test_fixed_time_drives_e_to_zero_on_a_static_density(mode, options):
    sc = _static(saturate=mode == "robust")
    episode = run_episode(tocc_env.parallel_env(sc), FixedTimeController(sc, mode, **options),
                          seed=3)
    e = _error(episode)
    assert e[0] > 10.0
    assert e[-1] < 0.1 and e[-250:].max() < 0.1     # the last 5 s, despite d = (sin t, cos t)


def test_fixed_time_tracks_a_moving_centroid_that_lloyd_lags():
    # One robot owns all of Q, so its centroid moves with the object at (0.5, 0.5) m/s whatever
    # the robot does: only the Ċ feed-forward removes the tracking error.
    moving = (RiskObject(5.0, 8.0, LinearPath((30.0, 30.0), (0.5, 0.5))),)
    sc = Scenario(speeds=(8.0,), objects=moving, base_risk=0.0, disturbance=1.0, resolution=50,
                  horizon=30.0)
    late = slice(-500, None)   # the last 5 s
    fixed = _error(run_episode(tocc_env.parallel_env(sc), FixedTimeController(sc), seed=1))
    lloyd = _error(run_episode(tocc_env.parallel_env(sc), LloydController(sc), seed=1))
    assert np.median(fixed[late]) < 0.05
    assert np.median(lloyd[late]) > 1.0


def test_lloyd_reaches_a_centroidal_configuration_without_disturbance():
    sc = _static(disturbance=0.0, horizon=40.0)
    episode = run_episode(tocc_env.parallel_env(sc), LloydController(sc), seed=3)

    def gradient(p, t):  # eq. (10): ∂H/∂p_i = (2 / v_i²) M_i (p_i − C_i), on the metric's own grid
        cells = metrics.cells(sc, p, t)
        return 2.0 / sc.speeds_array[:, None] ** 2 * cells.mass[:, None] * (p - cells.centroid)

    start = np.abs(gradient(episode.positions[0], 0.0)).max()
    end = np.abs(gradient(episode.positions[-1], episode.times[-1])).max()
    assert end < 1e-3 * start
    assert _error(episode)[-1] < 0.05


def test_greedy_lands_on_the_centroid_at_top_speed():
    sc = _static(disturbance=0.0, horizon=10.0)
    episode = run_episode(tocc_env.parallel_env(sc), GreedyCentroidController(sc), seed=3)
    speed = np.linalg.norm(episode.velocity[0], axis=-1)
    np.testing.assert_allclose(speed, sc.speeds_array)        # far away: full speed
    assert _error(episode)[-1] < 0.05
    assert math.isclose(episode.time_cost[-1], metrics.time_cost(sc, episode.positions[-1], 10.0))
