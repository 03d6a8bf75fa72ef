"""Unicycle motion and the lookahead-point mapping, as properties: the exact arc against a fine
numerical integration, the small-turn series against exact arithmetic, composition of steps,
the round trip of the two maps, and a controller that drives p̃ onto a target."""

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tocc_env.unicycle import (
    _SERIES_BELOW,
    DEFAULT_LOOKAHEAD,
    DEFAULT_MAX_TURN_RATE,
    _advance_unicycle,
    _sinc,
    _wrap,
    advance_unicycle,
    lookahead_points,
    lookahead_velocity,
    unicycle_actions,
)

SIDE = 1000.0        # far walls: the motion tests below must not touch them
FREE = np.zeros(2)   # no drift


def rk4(pos, head, v, w, duration, substeps):
    """ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω by classical RK4, vectorised over robots."""
    x, y, th = pos[:, 0].copy(), pos[:, 1].copy(), head.copy()
    h = duration / substeps

    def f(th_):
        return v * np.cos(th_), v * np.sin(th_), w

    for _ in range(substeps):
        k1 = f(th)
        k2 = f(th + 0.5 * h * k1[2])
        k3 = f(th + 0.5 * h * k2[2])
        k4 = f(th + h * k3[2])
        x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y = y + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        th = th + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    return np.stack((x, y), axis=1), th


def sinc_exact(h: float) -> Fraction:
    """sin(h)/h of the float h in exact rational arithmetic (40 terms: exact far past 1e-16)."""
    q, term, total = Fraction(h) ** 2, Fraction(1), Fraction(1)
    for k in range(1, 40):
        term *= -q / ((2 * k) * (2 * k + 1))
        total += term
    return total


def random_team(rng, n, turn=DEFAULT_MAX_TURN_RATE):
    actions = rng.uniform(-1.0, 1.0, (n, 2))
    speeds = rng.uniform(5.0, 14.0, n)
    positions = rng.uniform(450.0, 550.0, (n, 2))
    headings = rng.uniform(-math.pi, math.pi, n)
    return actions, speeds, turn, positions, headings


# --- the arc ------------------------------------------------------------------------------------

@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.01, 0.1, 0.5]),
       st.floats(0.5, 10.0))
def test_exact_arc_matches_fine_rk4(seed, duration, turn):
    rng = np.random.default_rng(seed)
    actions, speeds, _, pos, head = random_team(rng, 64, turn)
    actions[:4, 1] = [0.0, 1e-9, -1.0, 1.0]   # straight, barely turning, both full turns
    vel, got, got_head = advance_unicycle(actions, speeds, turn, True, pos, head, duration, FREE,
                                          SIDE)
    want, want_head = rk4(pos, head, actions[:, 0] * speeds, actions[:, 1] * turn, duration, 2000)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.cos(got_head), np.cos(want_head), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.sin(got_head), np.sin(want_head), rtol=0, atol=1e-12)
    v = actions[:, 0] * speeds
    np.testing.assert_allclose(vel, v[:, None] * np.stack((np.cos(head), np.sin(head)), 1),
                               rtol=1e-15, atol=1e-14)


def test_arc_matches_the_textbook_formula_away_from_small_turns():
    rng = np.random.default_rng(3)
    actions, speeds, turn, pos, head = random_team(rng, 200)
    actions[:, 1] = rng.choice([-1, 1], 200) * rng.uniform(0.1, 1.0, 200)
    duration = 0.3
    _, got, _ = advance_unicycle(actions, speeds, turn, True, pos, head, duration, FREE, SIDE)
    v, w = actions[:, 0] * speeds, actions[:, 1] * turn
    after = head + w * duration
    want = pos + (v / w)[:, None] * np.stack((np.sin(after) - np.sin(head),
                                             -(np.cos(after) - np.cos(head))), 1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)


@pytest.mark.parametrize("h", [0.0, 1e-300, 1e-12, 1e-6, 1e-3, _SERIES_BELOW * (1 - 1e-15),
                               _SERIES_BELOW, _SERIES_BELOW * (1 + 1e-15), 0.02, 0.3, 1.0, 3.0])
def test_sinc_is_correct_to_round_off_on_both_sides_of_the_series_threshold(h):
    for x in (h, -h):
        assert abs(Fraction(_sinc(x)) - sinc_exact(x)) <= 2 * 2.0**-53


def test_motion_is_continuous_across_the_series_threshold():
    # Turn rates stepping evenly through the point where ωΔ/2 crosses the threshold: the motion is
    # smooth, so the second differences of the positions are round-off, and a jump between the
    # branches would stand out in the two that straddle it.
    duration, speed, n = 0.1, 12.0, 41
    k = np.arange(n) - n // 2
    for sign in (1, -1):
        w = sign * 2 * _SERIES_BELOW / duration * (1 + k * 1e-11)
        assert (np.abs(w * duration / 2) < _SERIES_BELOW).sum() == n // 2
        actions = np.stack((np.ones(n), w), 1)
        _, p, head = advance_unicycle(actions, np.full(n, speed), 1.0, False,
                                      np.full((n, 2), 500.0), np.full(n, 0.7), duration, FREE,
                                      SIDE)
        assert np.abs(np.diff(p, 2, axis=0)).max() <= 4 * np.spacing(500.0)
        assert np.abs(np.diff(head, 2)).max() <= 4 * np.spacing(1.0)


def test_zero_turn_is_a_straight_line_and_keeps_the_heading():
    rng = np.random.default_rng(5)
    actions, speeds, turn, pos, head = random_team(rng, 50)
    actions[:, 1] = 0.0
    _, got, got_head = advance_unicycle(actions, speeds, turn, True, pos, head, 0.7, FREE, SIDE)
    v = actions[:, 0] * speeds * 0.7
    np.testing.assert_allclose(got, pos + v[:, None] * np.stack((np.cos(head), np.sin(head)), 1),
                               rtol=0, atol=1e-12)
    assert np.array_equal(got_head, head)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.001, 1.0))
def test_two_half_steps_equal_one_step(seed, duration):
    rng = np.random.default_rng(seed)
    actions, speeds, turn, pos, head = random_team(rng, 32)
    d1, d2 = rng.normal(0, 1, 2), rng.normal(0, 1, 2)
    _, once, head_once = advance_unicycle(actions, speeds, turn, True, pos, head, duration,
                                          d1 + d2, SIDE)
    _, half, head_half = advance_unicycle(actions, speeds, turn, True, pos, head, duration / 2,
                                          d1, SIDE)
    _, twice, head_twice = advance_unicycle(actions, speeds, turn, True, half, head_half,
                                            duration / 2, d2, SIDE)
    np.testing.assert_allclose(twice, once, rtol=0, atol=1e-11)
    np.testing.assert_allclose(np.cos(head_twice - head_once), 1.0, rtol=0, atol=1e-15)


# --- headings, saturation, walls, batches -------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-3, 200.0))
def test_headings_come_back_in_minus_pi_to_pi(seed, turn):
    rng = np.random.default_rng(seed)
    actions, speeds, _, pos, _ = random_team(rng, 64, turn)
    head = rng.uniform(-60.0, 60.0, 64)
    _, _, after = advance_unicycle(actions, speeds, turn, True, pos, head, 1.0, FREE, SIDE)
    assert ((after > -math.pi) & (after <= math.pi)).all()
    want = head + actions[:, 1] * turn
    np.testing.assert_allclose(np.cos(after), np.cos(want), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.sin(after), np.sin(want), rtol=0, atol=1e-12)


@pytest.mark.parametrize("angle, want", [(math.pi, math.pi), (-math.pi, math.pi),
                                         (3 * math.pi, math.pi), (-3 * math.pi, math.pi),
                                         (0.0, 0.0), (2 * math.pi, 0.0), (-0.5, -0.5)])
def test_wrap_edges(angle, want):
    assert _wrap(angle) == pytest.approx(want, abs=1e-15)
    assert -math.pi < _wrap(angle) <= math.pi


def test_saturate_clips_each_component_and_off_does_not():
    pos, head, spd = np.array([[500.0, 500.0]]), np.array([0.2]), np.array([10.0])
    big, box = np.array([[2.5, -4.0]]), np.array([[1.0, -1.0]])
    clipped = advance_unicycle(big, spd, 3.0, True, pos, head, 0.1, FREE, SIDE)
    for a, b in zip(clipped, advance_unicycle(box, spd, 3.0, True, pos, head, 0.1, FREE, SIDE)):
        assert np.array_equal(a, b)
    raw_vel, _, raw_head = advance_unicycle(big, spd, 3.0, False, pos, head, 0.1, FREE, SIDE)
    np.testing.assert_allclose(raw_vel, 25.0 * np.array([[math.cos(0.2), math.sin(0.2)]]))
    assert raw_head[0] == pytest.approx(0.2 - 1.2)


def test_walls_project_the_axle_and_the_robot_still_turns():
    pos = np.array([[0.0, 50.0], [100.0, 100.0]])
    head = np.array([math.pi, math.pi / 4])
    actions = np.array([[1.0, 0.5], [1.0, 0.0]])
    _, after, after_head = advance_unicycle(actions, np.array([10.0, 10.0]), 2.0, True, pos, head,
                                            0.1, np.array([0.0, 0.3]), 100.0)
    assert after[0, 0] == 0.0 and 50.0 < after[0, 1] < 51.0
    assert np.array_equal(after[1], [100.0, 100.0])
    assert after_head[0] == pytest.approx(-math.pi + 0.1)


def test_compiled_core_and_team_batches_agree_bit_for_bit():
    rng = np.random.default_rng(11)
    teams = [random_team(rng, 5) for _ in range(3)]
    drifts = rng.normal(0, 1, (3, 1, 2))
    stack = [np.stack([t[k] for t in teams]) for k in (0, 1, 3, 4)]
    batch = advance_unicycle(stack[0], stack[1], 4.0, True, stack[2], stack[3], 0.05, drifts, SIDE)
    for b, (act, spd, _, pos, head) in enumerate(teams):
        one = advance_unicycle(act, spd, 4.0, True, pos, head, 0.05, drifts[b, 0], SIDE)
        vel, out, hout = np.empty((5, 2)), np.empty((5, 2)), np.empty(5)
        _advance_unicycle(act, spd, 4.0, True, pos, head, 0.05, drifts[b, 0], SIDE, vel, out, hout)
        for got, core, whole in zip(one, (vel, out, hout), batch):
            assert np.array_equal(got, core)
            assert np.array_equal(got, whole[b])


# --- the lookahead point ------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.05, 3.0), st.floats(0.5, 20.0))
def test_round_trip_when_nothing_saturates(seed, ell, turn):
    rng = np.random.default_rng(seed)
    _, speeds, _, _, head = random_team(rng, 32, turn)
    # ‖u‖ ≤ min(v_i, ℓ·ω_max) bounds both of u's components in the robot's frame.
    reach = np.minimum(speeds, ell * turn)
    u = rng.normal(0, 1, (32, 2))
    u *= (reach * rng.uniform(0, 1, 32) / np.linalg.norm(u, axis=1))[:, None]
    a = unicycle_actions(u, head, speeds, turn, ell)
    assert (np.abs(a) <= 1).all()
    np.testing.assert_allclose(lookahead_velocity(a, head, speeds, turn, ell), u,
                               rtol=0, atol=1e-12)
    box = rng.uniform(-1, 1, (32, 2))
    np.testing.assert_allclose(
        unicycle_actions(lookahead_velocity(box, head, speeds, turn, ell), head, speeds, turn,
                         ell), box, rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.1, 1000.0))
def test_saturated_actions_clip_and_still_point_along_u(seed, scale):
    rng = np.random.default_rng(seed)
    _, speeds, turn, _, head = random_team(rng, 32)
    u = rng.normal(0, scale, (32, 2))
    a = unicycle_actions(u, head, speeds, turn, DEFAULT_LOOKAHEAD)
    assert (np.abs(a) <= 1).all()
    c, s = np.cos(head), np.sin(head)
    forward = (c * u[:, 0] + s * u[:, 1]) / speeds
    sideways = (c * u[:, 1] - s * u[:, 0]) / DEFAULT_LOOKAHEAD / turn
    np.testing.assert_allclose(a[:, 0], np.clip(forward, -1, 1), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(a[:, 1], np.clip(sideways, -1, 1), rtol=1e-14, atol=1e-15)
    # Per-component clipping keeps each component's sign, hence a descent direction for ‖p̃−x‖.
    got = lookahead_velocity(a, head, speeds, turn, DEFAULT_LOOKAHEAD)
    assert ((got * u).sum(axis=1) > 0).all()


def test_abeam_demand_turns_in_place_at_full_rate():
    head = np.array([0.0])
    a = unicycle_actions(np.array([[0.0, 10.0]]), head, np.array([10.0]), DEFAULT_MAX_TURN_RATE,
                         DEFAULT_LOOKAHEAD)
    np.testing.assert_allclose(a, [[0.0, 1.0]], atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.01, 0.1, 0.5]))
def test_lookahead_step_is_the_velocity_turned_by_half_the_heading_change(seed, duration):
    # Δp̃ = Δ·sinc(h)·R(h)·ṗ̃ with h = ωΔ/2: ties the arc, the points and the velocity map.
    rng = np.random.default_rng(seed)
    actions, speeds, turn, pos, head = random_team(rng, 32)
    ell = rng.uniform(0.1, 2.0)
    _, after, after_head = advance_unicycle(actions, speeds, turn, True, pos, head, duration,
                                            FREE, SIDE)
    step = lookahead_points(after, after_head, ell) - lookahead_points(pos, head, ell)
    vel = lookahead_velocity(actions, head, speeds, turn, ell)
    h = actions[:, 1] * turn * duration / 2
    shrink = np.sinc(h / np.pi) * duration
    rot = np.stack((np.cos(h) * vel[:, 0] - np.sin(h) * vel[:, 1],
                    np.sin(h) * vel[:, 0] + np.cos(h) * vel[:, 1]), 1)
    np.testing.assert_allclose(step, shrink[:, None] * rot, rtol=0, atol=1e-11)


def test_lookahead_points_sit_ell_ahead_of_the_axle():
    pos = np.array([[1.0, 2.0], [0.0, 0.0]])
    head = np.array([0.0, -math.pi / 2])
    np.testing.assert_allclose(lookahead_points(pos, head, 0.5), [[1.5, 2.0], [0.0, -0.5]],
                               atol=1e-15)


@pytest.mark.parametrize("duration, disturbed", [(0.01, False), (0.1, False), (0.01, True)])
def test_driving_the_lookahead_point_to_a_target_converges(duration, disturbed):
    # Starts all around the target and all headings: ahead, abeam and behind included.
    rng = np.random.default_rng(2)
    n = 48
    speeds = rng.uniform(8.0, 12.0, n)
    target = np.array([50.0, 50.0])
    bearing = np.linspace(0, 2 * math.pi, n, endpoint=False)
    pos = target + rng.uniform(5.0, 40.0, n)[:, None] * np.stack((np.cos(bearing),
                                                                  np.sin(bearing)), 1)
    head = rng.uniform(-math.pi, math.pi, n)
    k, t = 2.0, 0.0
    for _ in range(round(20.0 / duration)):
        p_tilde = lookahead_points(pos, head, DEFAULT_LOOKAHEAD)
        u = k * (target - p_tilde)
        if disturbed:   # the paper's d = (sin t, cos t), cancelled by a feed-forward
            u -= np.array([math.sin(t), math.cos(t)])
        u *= np.minimum(1.0, speeds / np.maximum(np.linalg.norm(u, axis=1), 1e-300))[:, None]
        a = unicycle_actions(u, head, speeds, DEFAULT_MAX_TURN_RATE, DEFAULT_LOOKAHEAD)
        drift = (np.array([math.cos(t) - math.cos(t + duration),
                           math.sin(t + duration) - math.sin(t)]) if disturbed else FREE)
        _, pos, head = advance_unicycle(a, speeds, DEFAULT_MAX_TURN_RATE, True, pos, head,
                                        duration, drift, 100.0)
        t += duration
    miss = np.linalg.norm(lookahead_points(pos, head, DEFAULT_LOOKAHEAD) - target, axis=1)
    assert miss.max() < 0.1, miss.max()


# --- errors -------------------------------------------------------------------------------------

def _args(change):
    args = {"actions": np.zeros((4, 2)), "speeds": np.ones(4), "max_turn_rate": 3.0,
            "saturate": True, "positions": np.full((4, 2), 5.0), "headings": np.zeros(4),
            "duration": 0.1, "drift": np.zeros(2), "side": 100.0}
    return {**args, **change}


@pytest.mark.parametrize("change, message", [
    ({"actions": np.zeros((3, 2))}, r"actions must have shape \(4, 2\), got \(3, 2\)"),
    ({"positions": np.zeros((4, 3)), "actions": np.zeros((4, 3))}, r"positions must have shape"),
    ({"headings": np.zeros((4, 1))}, r"headings must have shape \(4,\)"),
    ({"speeds": np.ones(5)}, r"speeds must have shape \(4,\)"),
    ({"speeds": np.array([1.0, 0.0, 1.0, 1.0])}, r"speeds .* must be > 0"),
    ({"actions": np.array([[0, 0], [np.nan, 0], [0, 0], [0, 0]])}, "actions contains NaN"),
    ({"positions": np.array([[0, 0], [0, 0], [np.inf, 0], [0, 0]])}, "positions contains NaN"),
    ({"headings": np.array([0, 0, 0, np.nan])}, "headings contains NaN"),
    ({"drift": np.array([np.nan, 0.0])}, "drift contains NaN"),
    ({"drift": np.zeros(3)}, r"drift must have shape \(2,\)"),
    ({"max_turn_rate": 0.0}, "max_turn_rate must be finite and > 0"),
    ({"max_turn_rate": math.nan}, "max_turn_rate must be finite and > 0"),
    ({"side": -1.0}, "side must be finite and > 0"),
    ({"duration": -0.1}, "duration must be finite and >= 0"),
])
def test_advance_rejects_bad_input_naming_it(change, message):
    with pytest.raises(ValueError, match=message):
        advance_unicycle(**_args(change))


def test_maps_reject_bad_input_naming_it():
    head, spd = np.zeros(4), np.ones(4)
    with pytest.raises(ValueError, match="u contains NaN"):
        unicycle_actions(np.full((4, 2), np.nan), head, spd, 3.0, 0.5)
    with pytest.raises(ValueError, match=r"headings must have shape \(4,\)"):
        unicycle_actions(np.zeros((4, 2)), np.zeros(3), spd, 3.0, 0.5)
    with pytest.raises(ValueError, match="lookahead must be finite and > 0"):
        unicycle_actions(np.zeros((4, 2)), head, spd, 3.0, 0.0)
    with pytest.raises(ValueError, match=r"actions must have shape \(\.\.\., N, 2\)"):
        lookahead_velocity(np.zeros(4), head, spd, 3.0, 0.5)
    with pytest.raises(ValueError, match="max_turn_rate must be finite and > 0"):
        lookahead_velocity(np.zeros((4, 2)), head, spd, -1.0, 0.5)
    with pytest.raises(ValueError, match="positions contains NaN"):
        lookahead_points(np.full((4, 2), np.inf), head, 0.5)
    with pytest.raises(TypeError, match="lookahead must be a real number"):
        lookahead_points(np.zeros((4, 2)), head, "far")
