"""The privileged planner: it obeys ‖u_i‖ ≤ v_i, escapes a basin greedy is stuck in, is
deterministic, and refuses bad parameters."""

from __future__ import annotations

import numpy as np
import pytest

import tocc_env
from baselines import PlannerController, make_policy
from tocc_env import RiskObject, Scenario
from tocc_env.paths import LinearPath
from tocc_env.rollout import run_episode

# Three narrow static peaks; two robots start on the left one, one between the two on the right.
# Greedy settles there: the lone robot's cell holds both right peaks and its centroid is their
# midpoint, a local minimum of H_t far above one robot per peak.
PEAKS = [(20.0, 50.0), (80.0, 20.0), (80.0, 80.0)]
THREE_PEAKS = Scenario(
    name="three-peaks", side=100.0, speeds=(10.0, 10.0, 10.0),
    initial_positions=((15.0, 45.0), (25.0, 55.0), (80.0, 50.0)), base_risk=0.01,
    objects=tuple(RiskObject(5.0, 6.0, LinearPath(p, (0.0, 0.0))) for p in PEAKS),
    disturbance=0.0, dt=0.05, horizon=20.0, resolution=50)


def test_planner_escapes_the_basin_greedy_settles_in():
    env = tocc_env.parallel_env(THREE_PEAKS)
    greedy = run_episode(env, make_policy("greedy", THREE_PEAKS))
    planner = run_episode(env, make_policy("planner", THREE_PEAKS))
    assert planner.final_time_cost < 0.3 * greedy.final_time_cost
    assert planner.mean_time_cost < 0.5 * greedy.mean_time_cost
    # One robot on each peak at the end.
    d = np.linalg.norm(planner.positions[-1][:, None] - np.array(PEAKS)[None], axis=-1)
    assert sorted(d.argmin(axis=1).tolist()) == [0, 1, 2] and d.min(axis=1).max() < 2.0


def test_flying_names_the_robots_sent_to_a_target_until_they_arrive():
    env = tocc_env.parallel_env(THREE_PEAKS)
    policy = make_policy("planner", THREE_PEAKS)
    obs, _ = env.reset()
    policy.reset()
    seen = []
    while env.agents:
        actions = policy(obs)
        seen.append(policy.flying.copy())
        for i, a in enumerate(env.possible_agents):
            if seen[-1][i]:   # in flight: top speed at the target, whatever the centroid
                assert np.linalg.norm(actions[a]) == pytest.approx(1.0)
        obs, *_ = env.step(actions)
    seen = np.array(seen)
    assert seen[0].any() and not seen[-1].any()   # sent off at the first plan, all arrived


@pytest.mark.parametrize("scenario", [
    pytest.param(tocc_env.scenarios.paper(dt=0.05, horizon=12.0, resolution=50), id="paper"),
    pytest.param(tocc_env.scenarios.randomized(10_003, n_robots=9).replace(
        dt=0.05, horizon=12.0, resolution=50), id="randomized-9"),
])
def test_planner_commands_stay_within_top_speed_and_repeat(scenario):
    env = tocc_env.parallel_env(scenario)
    policy = make_policy("planner", scenario, replan_period=1.0)
    assert policy.privileged and policy.name == "planner"
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=3)
        policy.reset()
        actions_seen = []
        while env.agents:
            actions = policy(obs)
            a = np.stack([actions[k] for k in env.possible_agents])
            assert np.all(np.linalg.norm(a, axis=1) <= 1.0 + 1e-6)
            actions_seen.append(a)
            obs, *_ = env.step(actions)
        runs.append(np.stack(actions_seen))
    np.testing.assert_array_equal(runs[0], runs[1])
    # The env's own record of the commanded velocity agrees: ‖u_i‖ ≤ v_i.
    episode = run_episode(env, policy, seed=4)
    speed = np.linalg.norm(episode.velocity, axis=-1)
    assert np.all(speed <= scenario.speeds_array * (1 + 1e-6))


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"replan_period": 0.0}, "replan_period"), ({"window": float("nan")}, "window"),
    ({"restarts": -1}, "restarts"), ({"restarts": 2.5}, "restarts"),
    ({"lookaheads": (2.0, -1.0)}, "lookaheads"), ({"margin": -0.1}, "margin"),
    ({"model_resolution": 2}, "model_resolution"),
])
def test_planner_refuses_bad_parameters(kwargs, field):
    with pytest.raises(ValueError, match=field):
        PlannerController(THREE_PEAKS, **kwargs)
    with pytest.raises(TypeError, match="known_future"):
        PlannerController(THREE_PEAKS, known_future="no")


@pytest.mark.parametrize("finish", [False, True])
def test_dagger_lets_the_planner_finish_its_flights_only_when_asked(finish):
    """A learner that stands still drives every decision (β = 0): alone it leaves the robots
    where they start; with ``finish_flights`` the planner flies the robots it sends off, and they
    reach the two peaks greedy never finds."""
    torch = pytest.importorskip("torch")
    from agents.imitation import Job, _net, rollout
    cfg = {"neighbors": 2, "risk_map": 2, "hidden": 8, "rounds": 1, "repeat": 1,
           "greedy_radius": None, "inputs": "side", "finish_flights": finish}
    still = _net(cfg, None).state_dict()
    still["head.2.weight"] = torch.zeros_like(still["head.2.weight"])
    still["head.2.bias"] = torch.zeros_like(still["head.2.bias"])
    blocks, _ = rollout(Job(THREE_PEAKS, 0, 0.0, still, cfg, rng_seed=0))
    where = tocc_env.parallel_env(THREE_PEAKS, n_neighbors=2, risk_map=2).layout.slices["position"]
    first, last = (b[:, where] * THREE_PEAKS.side for b in (blocks[0], blocks[-1]))
    moved = np.linalg.norm(last - first, axis=1)
    if not finish:
        np.testing.assert_array_equal(moved, 0.0)
        return
    d = np.linalg.norm(last[:, None] - np.array(PEAKS)[None], axis=-1)
    assert moved.max() > 20.0 and np.sort(d.min(axis=0))[:2].max() < 2.0


def _relocated_mean_cost(scenario: Scenario, robot: int | None, point: np.ndarray | None,
                         window: float) -> float:
    """Mean H_t over ``window`` s in the env itself: ``robot`` flies to ``point`` at top speed
    and then tracks greedily, the others greedy throughout (None: nobody flies)."""
    env = tocc_env.parallel_env(scenario.replace(horizon=window))
    greedy = make_policy("greedy", scenario)
    obs, _ = env.reset()
    costs, flying = [env.sim.stats.time_cost], robot is not None
    while env.agents:
        actions = greedy(obs)
        if flying:
            to = point - env.sim.positions[robot]
            flying = np.linalg.norm(to) > 1.0
            if flying:
                actions[env.agents[robot]] = (to / np.linalg.norm(to)).astype(np.float32)
        obs, *_ = env.step(actions)
        costs.append(env.sim.stats.time_cost)
    return float(np.mean(costs[:-1]))


def test_relocation_gains_find_the_empty_peak_and_match_the_env():
    planner = PlannerController(THREE_PEAKS)
    p = np.array(THREE_PEAKS.initial_positions)
    offsets = tocc_env.ObservationLayout(risk_map=8).map_centres(THREE_PEAKS.side)
    gains = planner.relocation_gains(p, 0.0, offsets)
    points = p[:, None] + offsets[None]
    assert gains.shape == (3, 64)
    np.testing.assert_array_equal(np.isnan(gains), ~((points >= 0) & (points <= 100)).all(-1))
    # The best relocation sends one of the two robots on the left peak toward an empty one:
    # within a block (25 m) of it, where it tracks greedily the rest of the way.
    i, k = np.unravel_index(np.nanargmax(gains), gains.shape)
    assert i in (0, 1) and gains[i, k] > 0.2
    assert np.linalg.norm(points[i, k] - np.array(PEAKS[1:]), axis=1).min() < 25.0
    # Independent of the model: the same flight in the env itself, over the planner's window.
    window = planner.window
    measured = 1.0 - (_relocated_mean_cost(THREE_PEAKS, i, points[i, k], window)
                      / _relocated_mean_cost(THREE_PEAKS, None, None, window))
    assert measured == pytest.approx(gains[i, k], abs=0.03)
    # Scoring some robots only leaves the others' rows NaN and changes nothing else.
    some = planner.relocation_gains(p, 0.0, offsets, robots=[2])
    assert np.isnan(some[:2]).all()
    np.testing.assert_array_equal(some[2], gains[2])


def test_without_the_known_future_the_planner_scores_on_the_present_density():
    """``known_future=False``: a moving peak is scored as if it stayed where it is now, which is
    what the planner knowing the future of a world whose peak stands there computes."""
    def world(velocity):
        return THREE_PEAKS.replace(objects=(
            RiskObject(5.0, 6.0, LinearPath((30.0, 50.0), velocity)),
            *THREE_PEAKS.objects[1:]))
    moving, standing = world((4.0, 0.0)), world((0.0, 0.0))
    p = np.array(THREE_PEAKS.initial_positions)
    offsets = tocc_env.ObservationLayout(risk_map=4).map_centres(THREE_PEAKS.side)
    present = PlannerController(moving, known_future=False).relocation_gains(p, 0.0, offsets)
    np.testing.assert_allclose(
        present, PlannerController(standing).relocation_gains(p, 0.0, offsets), atol=1e-12)
    assert not np.allclose(PlannerController(moving).relocation_gains(p, 0.0, offsets), present,
                           equal_nan=True)
    # Its plans too: an episode of the planner without the future in a world that stands still
    # is the planner's own.
    env = tocc_env.parallel_env(THREE_PEAKS)
    a = run_episode(env, make_policy("planner", THREE_PEAKS, known_future=False))
    b = run_episode(env, make_policy("planner", THREE_PEAKS))
    assert a.mean_time_cost == b.mean_time_cost
