"""The fixed-time sliding-mode coverage controller of Sun et al. (2022), eqs. (11)–(13).

Per robot and per axis, a guide g moves toward the centroid C with the fixed-time law (12),

    ġ = Ċ − k1 |e|^α1 sgn(e) − k2 |e|^α2 sgn(e),      e = p − C,

and the input (13) keeps the robot on the sliding surface s = p − g against the disturbance:

    u = ġ − b1 |s|^β1 sgn(s) − b2 |s|^β2 sgn(s) − ρ sgn(s).

:func:`fixed_time_bounds` gives the fixed times T1 (s reaches 0) and T2 (e reaches 0) with the
corrected formulas of DESIGN.md (gap 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np

from baselines._local import LocalController
from tocc_env._validation import check_keys
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario

MODES = ("robust", "paper")


class FixedTimeBounds(NamedTuple):
    """The fixed times of Theorems 1 and 2, s: ``T1`` for s = 0, ``T2`` for e = 0 (T2 > T1)."""

    T1: float
    T2: float


def _reach_time(low_gain: float, high_gain: float, low: float, high: float) -> float:
    """Bound on the time for x to reach 0 under ẋ·x ≤ −a|x|^(low+1) − b|x|^(high+1).

    With V = x²/2, |x|^(β+1) = 2^((β+1)/2) V^((β+1)/2), so V̇ ≤ −2^p a V^p − 2^q b V^q with
    p = (low+1)/2 < 1 < q = (high+1)/2, and Lemma 2 bounds the time by
    1/(2^p a (1−p)) + 1/(2^q b (q−1)). The paper prints 2·a^(2/(β+1)) where 2^p·a belongs, and
    flips the sign of b's exponent (DESIGN.md gap 4).
    """
    p, q = (low + 1.0) / 2.0, (high + 1.0) / 2.0
    return 1.0 / (2.0**p * low_gain * (1.0 - p)) + 1.0 / (2.0**q * high_gain * (q - 1.0))


@dataclass(frozen=True)
class FixedTimeGains:
    """The controller's parameters, named as in the paper; Section 5's values are the defaults.

    x-axis: ``k1, k2, alpha1, alpha2`` (guide, eq. 12) and ``b1, b2, beta1, beta2`` (input, eq. 13);
    y-axis: ``k3, k4, alpha3, alpha4, b3, b4, beta3, beta4``, each equal to its x counterpart when
    left ``None``. ``rho`` is the disturbance bound ρ > ‖d‖.

    Constraints (a ``ValueError`` names the parameter that breaks one): every gain and ρ positive,
    0 < α1, α3, β1, β3 < 1 < α2, α4, β2, β4. The paper's text asks −1 < β1 < 0, but |s|^β1 sgn(s)
    is then unbounded at s = 0, an infinite, chattering input in discrete time; its own simulation
    uses β1 = 0.5 (DESIGN.md gap 3).
    """

    k1: float = 0.2
    k2: float = 0.2
    k3: float | None = None
    k4: float | None = None
    alpha1: float = 0.8
    alpha2: float = 2.0
    alpha3: float | None = None
    alpha4: float | None = None
    b1: float = 0.2
    b2: float = 0.2
    b3: float | None = None
    b4: float | None = None
    beta1: float = 0.5
    beta2: float = 2.0
    beta3: float | None = None
    beta4: float | None = None
    rho: float = 1.2

    def __post_init__(self) -> None:
        for y_name, x_name in (("k3", "k1"), ("k4", "k2"), ("alpha3", "alpha1"),
                               ("alpha4", "alpha2"), ("b3", "b1"), ("b4", "b2"),
                               ("beta3", "beta1"), ("beta4", "beta2")):
            if getattr(self, y_name) is None:
                object.__setattr__(self, y_name, getattr(self, x_name))
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
            if not f.name.startswith(("alpha", "beta")) and value <= 0:
                raise ValueError(f"{f.name} must be positive, got {value!r}")
        for name in ("alpha1", "alpha3", "beta1", "beta3"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                extra = (" (the paper's text allows −1 < β < 0, but |s|^β sgn(s) is then unbounded "
                         "at s = 0: an infinite, chattering input; its simulation uses 0.5)"
                         if name.startswith("beta") and value < 0 else "")
                raise ValueError(f"{name} must lie in (0, 1), got {value!r}{extra}")
        for name in ("alpha2", "alpha4", "beta2", "beta4"):
            value = getattr(self, name)
            if not value > 1.0:
                raise ValueError(f"{name} must exceed 1, got {value!r}")

    def bounds(self) -> FixedTimeBounds:
        """T1 and T2 with the corrected formulas; the slower axis sets each."""
        t1 = (_reach_time(self.b1, self.b2, self.beta1, self.beta2),
              _reach_time(self.b3, self.b4, self.beta3, self.beta4))
        te = (_reach_time(self.k1, self.k2, self.alpha1, self.alpha2),
              _reach_time(self.k3, self.k4, self.alpha3, self.alpha4))
        return FixedTimeBounds(max(t1), max(t1[0] + te[0], t1[1] + te[1]))


def fixed_time_bounds(**gains: float) -> FixedTimeBounds:
    """T1 (sliding surface reached) and T2 (centroid reached) for :class:`FixedTimeGains` keywords.

    ``fixed_time_bounds()`` gives the paper's gains: T1 ≈ 15.4 s, T2 ≈ 45.8 s.
    """
    check_keys(gains, [f.name for f in fields(FixedTimeGains)], "fixed-time gain")
    return FixedTimeGains(**gains).bounds()


def _two_term(x: np.ndarray, sign: np.ndarray, gain_lo: np.ndarray, gain_hi: np.ndarray,
              power_lo: np.ndarray, power_hi: np.ndarray) -> np.ndarray:
    """(a|x|^p + b|x|^q)·sign, per axis: the fixed-time reaching term of eqs. (12) and (13)."""
    mag = np.abs(x)
    return (gain_lo * mag**power_lo + gain_hi * mag**power_hi) * sign


class FixedTimeController(LocalController):
    """The fixed-time sliding-mode coverage controller, eqs. (11)–(13) of Sun et al. (2022).

    ## Description
    Each robot keeps a guide g_i (g_i(0) = p_i(0), so s_i(0) = 0; DESIGN.md gap 5) that eq. (12)
    drives onto the centroid C_i in fixed time, and eq. (13) holds the robot on the sliding
    surface s_i = p_i − g_i against any disturbance ‖d‖ < ρ. Theorem 1 bounds the time to reach
    s = 0 by T1, Theorem 2 that to reach e = 0 by T2 (:attr:`bounds`), for any start, provided the
    input is unbounded.

    Ċ_i, which the paper calls "bounded" without saying how it is obtained, is the backward
    difference of the observed centroid over ``derivative_window`` seconds, low-pass filtered
    with time constant ``filter_tau`` (DESIGN.md gap 7). Both must stay short: the estimate feeds
    back through ∂C/∂p, and a slower filter makes the loop oscillate.

    ## Modes
    - ``"paper"``: exactly as printed, no saturation. On the paper's scenario it needs inputs of
      hundreds of m/s against top speeds of 8–12 m/s, so it runs only on a scenario with
      ``saturate=False`` (``paper().replace(saturate=False)``): constructing it on a saturating
      one raises ``ValueError``.
    - ``"robust"`` (default): ‖u_i‖ ≤ v_i, with anti-windup: the guide's speed is clipped to
      ‖ġ_i‖ ≤ ``guide_speed``·v_i, leaving the rest of v_i to reject ρ. Saturating u alone would
      let g run away from a robot that cannot follow (|s| grows to hundreds of metres).
      ``boundary_layer`` = ε replaces sgn(s) by tanh(s/ε), which removes the chattering of the
      discrete-time switching term at the price of a band |s| ≲ ε.

    ## Arguments
    - ``scenario``: the scenario the policy runs on; its ``rho`` is the default ρ.
    - ``mode``: ``"robust"`` or ``"paper"``.
    - ``k1`` … ``k4``, ``alpha1`` … ``alpha4``, ``b1`` … ``b4``, ``beta1`` … ``beta4``, ``rho``:
      the paper's gains, see :class:`FixedTimeGains` (defaults: Section 5's, y equal to x).
    - ``guide_speed``: robust mode only, the anti-windup limit as a fraction of v_i (0.7).
    - ``boundary_layer``: robust mode only, ε in m, or ``None`` for sgn (the default).
    - ``derivative_window``, ``filter_tau``: the Ċ estimator, s (0.1 and 0.1).
    - ``layout``: the env's observation layout (default ``ObservationLayout()``).

    ## Observations used
    Own position, own top speed, the centroid offset (so C_i = p_i + offset) and the dispatched
    flag; ρ is the scenario's declared disturbance bound. Nothing privileged.

    ## State
    After each call, :attr:`last_s` (s_i), :attr:`last_e` (e_i = p_i − C_i), :attr:`last_u`
    (u_i before the env applies it, m/s) and :attr:`guide` (g_i), all (N, 2) in SI units, for
    traces such as the paper's Fig. 3a–d.
    """

    def __init__(self, scenario: Scenario, mode: str = "robust", *,
                 guide_speed: float | None = None, boundary_layer: float | None = None,
                 derivative_window: float = 0.1, filter_tau: float = 0.1,
                 layout: ObservationLayout | None = None, **gains: float):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
        if mode == "paper" and (guide_speed is not None or boundary_layer is not None):
            raise ValueError("mode='paper' is the controller exactly as printed: guide_speed and "
                             "boundary_layer belong to mode='robust'")
        check_keys(gains, [f.name for f in fields(FixedTimeGains)], "fixed-time gain")
        self.gains = FixedTimeGains(**{"rho": scenario.rho, **gains})
        self.mode = mode
        self.guide_speed = (None if mode == "paper"
                            else _positive(0.7 if guide_speed is None else guide_speed,
                                           "guide_speed"))
        self.boundary_layer = (None if boundary_layer is None
                               else _positive(boundary_layer, "boundary_layer"))
        super().__init__(scenario, name="fixed_time" if mode == "robust" else "fixed_time_paper",
                         saturate=mode == "robust", layout=layout)
        period = self.control_period
        self._window = max(1, round(_positive(derivative_window, "derivative_window") / period))
        self._smoothing = 1.0 - math.exp(-period / _positive(filter_tau, "filter_tau"))
        g = self.gains
        self._guide_gains = tuple(np.array(pair) for pair in (
            (g.k1, g.k3), (g.k2, g.k4), (g.alpha1, g.alpha3), (g.alpha2, g.alpha4)))
        self._input_gains = tuple(np.array(pair) for pair in (
            (g.b1, g.b3), (g.b2, g.b4), (g.beta1, g.beta3), (g.beta2, g.beta4)))
        self.reset()

    @property
    def bounds(self) -> FixedTimeBounds:
        """T1 and T2 of this controller's gains."""
        return self.gains.bounds()

    def reset(self) -> None:
        n = self.scenario.n_robots
        self._calls = 0
        self._history = np.zeros((self._window + 1, n, 2))   # ring buffer of observed centroids
        self._rate = np.zeros((n, 2))                        # filtered Ċ estimate
        self.guide = np.zeros((n, 2))
        self.last_s = np.zeros((n, 2))
        self.last_e = np.zeros((n, 2))
        self.last_u = np.zeros((n, 2))

    def control(self, local: dict[str, np.ndarray]) -> np.ndarray:
        p, c, v = local["position"], local["centroid"], local["speed"]
        k, size = self._calls, self._window + 1
        if k == 0:
            self.guide = p.copy()
            self._history[:] = c
        else:
            span = min(k, self._window)
            raw = (c - self._history[(k - span) % size]) / (span * self.control_period)
            self._rate += self._smoothing * (raw - self._rate)
        self._history[k % size] = c
        self._calls = k + 1
        # A dispatched robot is flown by the env: re-anchor its guide so it returns onto s = 0.
        away = local["dispatched"] > 0.5
        self.guide[away] = p[away]

        e = p - c
        s = p - self.guide
        g_dot = self._rate - _two_term(e, np.sign(e), *self._guide_gains)
        if self.mode == "robust":
            g_dot = _clip_norm(g_dot, self.guide_speed * v)
        switch = np.sign(s) if self.boundary_layer is None else np.tanh(s / self.boundary_layer)
        u = g_dot - _two_term(s, switch, *self._input_gains) - self.gains.rho * switch
        if self.mode == "robust":
            u = _clip_norm(u, v)
        # Zero-order hold, like the robot's own motion over the control period.
        self.guide = self.guide + g_dot * self.control_period
        self.last_s, self.last_e, self.last_u = s, e, u
        return u.copy()


def _clip_norm(vectors: np.ndarray, limit: np.ndarray) -> np.ndarray:
    norm = np.hypot(vectors[:, 0], vectors[:, 1])
    scale = np.minimum(1.0, limit / np.maximum(norm, 1e-300))
    return vectors * scale[:, None]


def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 \
            or not math.isfinite(value):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)
