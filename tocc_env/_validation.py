"""Small input checks shared by the scenario, the paths and the envs.

Each raises ``TypeError`` / ``ValueError`` with a message that names the offending value and what
is allowed, so a user never meets a NaN deep inside numpy instead.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from numbers import Integral, Real
from typing import Any

import numpy as np
from numba import njit


def finite_float(value: Any, name: str, *, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    if minimum is not None and out < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {out}")
    return out


def positive_float(value: Any, name: str) -> float:
    out = finite_float(value, name)
    if out <= 0.0:
        raise ValueError(f"{name} must be > 0, got {out}")
    return out


def positive_finite(value: Any, name: str) -> float:
    """``value`` as a float in (0, inf): numbers and numeric strings, not bools."""
    if isinstance(value, bool):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None
    if not (0.0 < out < math.inf):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return out


def positive_int(value: Any, name: str, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    out = int(value)
    if out < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {out}")
    return out


def point(value: Any, name: str) -> tuple[float, float]:
    try:
        items = tuple(value)
    except TypeError:
        raise TypeError(f"{name} must be a pair (x, y), got {value!r}") from None
    if len(items) != 2:
        raise ValueError(f"{name} must be a pair (x, y), got {len(items)} values: {value!r}")
    return finite_float(items[0], f"{name} x"), finite_float(items[1], f"{name} y")


def check_keys(data: dict[str, Any], allowed: Iterable[str], what: str) -> None:
    """Reject unknown keys, suggesting the closest allowed one (a misspelling is the usual cause)."""
    allowed = list(allowed)
    for key in data:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown {what} key {key!r}{hint}; allowed: {sorted(allowed)}")


def as_action(action: Any, who: str, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a float array of ``shape``, or an error naming ``who`` sent it."""
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"action for {who} must be numbers of shape {shape}, got {action!r}") from None
    if a.shape != shape:
        raise ValueError(f"action for {who} must have shape {shape}, got shape {a.shape}")
    return a


@njit(cache=True)
def _within(values, limit):
    # One compiled pass, for a team of four as for a batch: it beat both a Python loop over the
    # floats and numpy's reductions. NaN fails the comparisons; inf fails the second even where
    # the action space is unbounded (limit = inf).
    for v in values:
        a = abs(v)
        if not (a <= limit and a < np.inf):
            return False
    return True


def check_actions(actions: np.ndarray, names: list[str], bound: float) -> np.ndarray:
    """Reject NaN / inf rows and rows outside [-bound, bound], naming the robots at fault.

    ``actions`` is (N, 2) for one team, or (B, N, 2) for B teams, whose culprits are then named
    ``"env b robot_i"``; ``names`` are the N robots' names.
    """
    limit = bound * (1.0 + 1e-6)
    if _within(actions.reshape(-1), limit):
        return actions
    bad = ~np.isfinite(actions).all(axis=-1)
    if bad.any():
        raise ValueError(f"action for {_culprits(bad, names)} contains NaN or inf: "
                         f"{actions[bad].tolist()}")
    out = np.abs(actions).max(axis=-1) > limit
    if out.any():
        raise ValueError(f"action for {_culprits(out, names)} = {actions[out].tolist()} is outside "
                         f"the action space [-{bound}, {bound}]² (fractions of each robot's top "
                         f"speed)")
    return actions


def _culprits(mask: np.ndarray, names: list[str]) -> list[str]:
    return [(f"env {at[0]} " if len(at) > 1 else "") + names[at[-1]] for at in np.argwhere(mask)]


def check_positions(positions: Any, scenario: Any) -> np.ndarray:
    """Robot positions as a float (N, 2) array inside Q, or an error naming the robots at fault."""
    try:
        p = np.asarray(positions, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"positions must be an (N, 2) array of numbers, got {positions!r}") from None
    n = scenario.n_robots
    if p.shape != (n, 2):
        raise ValueError(f"positions must have shape ({n}, 2) for the scenario's {n} robots, "
                         f"got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("positions contain NaN or inf")
    outside = np.flatnonzero(((p < 0) | (p > scenario.side)).any(axis=1))
    if outside.size:
        raise ValueError(f"robots {outside.tolist()} are outside Q = [0, {scenario.side}]²: "
                         f"{p[outside].tolist()}")
    if scenario.geodesic:
        for i, q in enumerate(p):
            where = scenario.where_blocked(q)
            if where:
                raise ValueError(f"robot {i} at {q.tolist()} is {where}: robots stand in free "
                                 f"space")
    return p
