"""The compiled motion step against the numpy expressions it stands for, to the bit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tocc_env.dynamics import advance, move


def numpy_advance(actions, speeds, saturate, positions, duration, drift, side):
    a = np.array(actions, dtype=float)
    if saturate:
        norms = np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1])
        over = norms > 1.0
        a[over] /= norms[over, None]
    velocity = a * speeds[..., None]
    return velocity, np.clip(positions + velocity * duration + drift, 0.0, side)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 7), st.integers(0, 4), st.booleans(), st.integers(0, 2**32 - 1))
def test_advance_equals_numpy_bit_for_bit(n, teams, saturate, seed):
    rng = np.random.default_rng(seed)
    lead = (teams,) if teams else ()
    actions = rng.uniform(-1.5, 1.5, lead + (n, 2)).astype(np.float32)
    speeds = rng.uniform(0.5, 20.0, lead + (n,))
    positions = rng.uniform(-5.0, 105.0, lead + (n, 2))
    drift = rng.normal(0.0, 3.0, (teams, 1, 2) if teams else (2,))
    want = numpy_advance(actions, speeds, saturate, positions, 0.1, drift, 100.0)
    got = advance(actions, speeds, saturate, positions, 0.1, drift, 100.0)
    for w, g in zip(want, got):
        assert np.array_equal(w, g)
    np.testing.assert_array_equal(move(positions, want[0], 0.1, drift, 100.0), want[1])


def test_bad_shapes_raise_naming_the_argument():
    pos = np.zeros((4, 2))
    with pytest.raises(ValueError, match="actions must have shape"):
        advance(np.zeros((3, 2)), np.ones(4), True, pos, 0.1, np.zeros(2), 100.0)
    with pytest.raises(ValueError, match="speeds must have shape"):
        advance(np.zeros((4, 2)), np.ones(5), True, pos, 0.1, np.zeros(2), 100.0)
    with pytest.raises(ValueError, match="drift must have one"):
        move(np.zeros((3, 4, 2)), np.zeros((3, 4, 2)), 0.1, np.zeros((2, 1, 2)), 100.0)
    with pytest.raises(ValueError, match="positions must have shape"):
        move(np.zeros((4, 3)), np.zeros((4, 3)), 0.1, np.zeros(2), 100.0)
