"""Robustness of the env APIs under random use (issue 12, item 6).

Hypothesis state machines drive the PettingZoo ParallelEnv, its AEC form, the Gymnasium env and
the Gymnasium vector env through reset, step (valid and invalid actions), state, render, close
and the other public calls, in random orders, on random small scenarios. Each machine keeps a
*twin*: an env built alike that receives only the valid calls. After every call the env must
match its twin bit for bit (positions, time, steps, observations, generator state, accidents),
so a rejected call that moved a robot, advanced time or consumed randomness is caught, and so is
one that left the env unable to take the next valid call (which must then succeed). Every
invalid call must raise the error the class docstring documents, naming what was wrong.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
from gymnasium import error as gym_error
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    invariant,
    precondition,
    rule,
)

import tocc_env
from tocc_env import CoverageEnv, CoverageVectorEnv, RandomizedFamily, RiskObject, Scenario
from tocc_env.paths import LinearPath

# Derandomized and database-less, so CI draws the same cases on every run.
MACHINE = settings(max_examples=30, stateful_step_count=30, deadline=None, derandomize=True,
                   database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

DT = 0.05
# Most machines start with a seeded reset (the calls before one are few and all refused).
FIRST_RESET = st.sampled_from([None, 0, 1, 2, 3, 2**32 - 1])
FRAME = (512, 512, 3)


# ---- random small worlds -----------------------------------------------------------------------
@st.composite
def worlds(draw, *, rewards: tuple[str, ...] = ("team", "marginal", "cell")
           ) -> tuple[Scenario | RandomizedFamily, dict[str, Any]]:
    """A small, fast scenario (or family) and the env keywords to build it with."""
    n = draw(st.integers(2, 6))
    steps, frame_skip = draw(st.integers(1, 4)), draw(st.integers(1, 2))
    common = {
        "resolution": draw(st.integers(16, 40)), "dt": DT, "frame_skip": frame_skip,
        "horizon": steps * frame_skip * DT, "saturate": draw(st.booleans()),
        "accident_rate": draw(st.sampled_from([0.0, 0.0, 5.0, 40.0])),
        "dwell_time": draw(st.sampled_from([0.0, 0.05])),
    }
    if draw(st.integers(0, 4)) == 0:
        scenario: Scenario | RandomizedFamily = RandomizedFamily(n, common)
    else:
        side = draw(st.sampled_from([10.0, 100.0]))
        objects = tuple(
            RiskObject(draw(st.floats(0.5, 5.0)), side * draw(st.floats(0.05, 0.3)),
                       LinearPath((side * draw(st.floats(0, 1)), side * draw(st.floats(0, 1))),
                                  (draw(st.floats(-2, 2)), draw(st.floats(-2, 2)))))
            for _ in range(draw(st.integers(0, 2))))
        scenario = Scenario(
            speeds=tuple(draw(st.lists(st.floats(2.0, 14.0), min_size=n, max_size=n))),
            side=side, objects=objects, disturbance=draw(st.sampled_from([0.0, 1.0])),
            **common)
    kwargs = {"risk_patch": draw(st.sampled_from([0, 3])),
              "n_neighbors": draw(st.integers(1, 4)),
              "render_mode": draw(st.sampled_from([None, "rgb_array"]))}
    if len(rewards) > 1:
        kwargs["reward"] = draw(st.sampled_from(rewards))
    return scenario, kwargs


# Start positions that must be refused: the error each raises and what its message says.
BAD_POSITIONS = {
    "outside": (ValueError, "outside Q"), "nan": (ValueError, "NaN or inf"),
    "inf": (ValueError, "NaN or inf"), "rows": (ValueError, "must have shape"),
    "columns": (ValueError, "must have shape"), "ragged": (TypeError, "array of numbers"),
    "text": (TypeError, "array of numbers"),
}


def bad_positions(kind: str, n: int, side: float) -> Any:
    p = np.full((n, 2), side / 2)
    if kind == "outside":
        p[-1, 0] = side * 1.01
    elif kind == "nan":
        p[0, 1] = np.nan
    elif kind == "inf":
        p[0, 0] = -np.inf
    elif kind == "rows":
        p = np.full((n + 1, 2), side / 2)
    elif kind == "columns":
        p = np.full((n, 3), side / 2)
    elif kind == "ragged":
        return [[1.0, 2.0]] * (n - 1) + [[1.0]]
    else:
        return "the middle"
    return p


def positions_in(n: int, side: float) -> st.SearchStrategy[np.ndarray]:
    """Start positions anywhere in Q, its edges included."""
    return hnp.arrays(np.float64, (n, 2), elements=st.floats(0.0, side))


def actions_in(shape: tuple[int, ...], saturate: bool) -> st.SearchStrategy[np.ndarray]:
    """Actions inside the action space: the box [-1, 1] (edges included) or, unsaturated, any
    finite command (fractions of top speed well beyond 1)."""
    limit = 1.0 if saturate else 50.0
    return hnp.arrays(np.float32, shape, elements=st.floats(-limit, limit, width=32))


# Invalid values for one robot's action, and the error each raises.
BAD_ACTIONS = {"nan": ValueError, "inf": ValueError, "outside": ValueError, "long": ValueError,
               "scalar": ValueError, "text": TypeError}


def bad_action(kind: str, good: np.ndarray) -> Any:
    a = np.array(good, dtype=np.float32)
    if kind == "nan":
        a[..., 0] = np.nan
    elif kind == "inf":
        a[..., 1] = np.inf
    elif kind == "outside":
        a[..., 0] = 1.5
    elif kind == "long":
        return np.zeros(3, np.float32)
    elif kind == "scalar":
        return np.float32(0.5)
    else:
        return "north"
    return a


def same(a: Any, b: Any) -> bool:
    """Deep, bit-for-bit equality of nested dicts / lists / arrays (NaN equals NaN)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return (isinstance(b, (list, tuple)) and len(a) == len(b)
                and all(same(x, y) for x, y in zip(a, b)))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and (
            a.tobytes() == b.tobytes() if a.dtype != object else same(a.tolist(), b.tolist()))
    nan = isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b)
    return nan or a == b


def rng_state(env: Any) -> Any:
    # The attribute, not gymnasium's np_random property, which seeds a fresh generator from
    # entropy when there is none.
    gen = env._np_random
    return None if gen is None else gen.bit_generator.state


def sim_view(sim) -> dict[str, Any]:
    """What a rejected call must not change in one world."""
    view = {"positions": sim.positions, "time": sim.time, "steps": sim.steps,
            "scenario": sim.scenario, "accident_log": list(sim.accident_log),
            "dispatched": sim.dispatched.copy()}
    if sim.stats is not None:
        view.update(observations=sim.observations(), state=sim.state(),
                    infos=sim.robot_infos(), rewards=sim.rewards())
    return view


# ---- the shared part of the single-env machines ---------------------------------------------
class ShellMachine(RuleBasedStateMachine):
    """Reset (valid and invalid), render and close for an env with a ``sim``, checked against a
    twin that never sees the invalid calls. Subclasses build the env and add their steps."""

    has_state = True   # the env has state(), the global state for centralized critics
    # Calls before the first reset are the env's to refuse (not a wrapper's).
    own_errors_before_reset = True

    def __init__(self):
        super().__init__()
        self.env = self.twin = None
        self.started = False   # reset at least once
        self.live = False      # an episode is running (not truncated)

    def make(self, scenario: Scenario | RandomizedFamily, kwargs: dict[str, Any]) -> Any:
        raise NotImplementedError

    def core(self, env: Any) -> Any:
        """The object holding ``sim`` (the env itself unless wrapped)."""
        return env

    def check_reset(self, out: Any) -> None:
        """The reset outputs of one env kind."""
        raise NotImplementedError

    @initialize(world=worlds(), first=FIRST_RESET)
    def build(self, world, first):
        scenario, kwargs = world
        self.env, self.twin = self.make(scenario, kwargs), self.make(scenario, kwargs)
        self.n = self.core(self.env).sim.n
        self.render_mode = kwargs["render_mode"]
        if first is not None:
            self.check_reset(self.both(lambda e: e.reset(seed=first)))
            self.started = self.live = True

    def refused_step(self) -> tuple[type[Exception], str] | None:
        """The error a step must raise whatever its actions, from the model of the episode."""
        if not self.started:
            return RuntimeError, "before reset"
        if not self.live:
            return RuntimeError, "episode is over"
        return None

    @property
    def side(self) -> float:
        return self.core(self.env).scenario.side

    def both(self, call):
        """Apply a valid call to the env and its twin; they must answer alike."""
        out, twin_out = call(self.env), call(self.twin)
        assert same(out, twin_out)
        return out

    def reject(self, error: type[Exception], match: str, call) -> None:
        """An invalid call: the env alone gets it, and it must raise ``error``."""
        with pytest.raises(error, match=match):
            call(self.env)

    def view(self, env) -> dict[str, Any]:
        core = self.core(env)
        # Generators are compared once seeded: before, each env's comes from entropy.
        return {"rng": rng_state(core) if self.started else None, **sim_view(core.sim)}

    @invariant()
    def matches_twin(self):
        if self.env is not None:
            assert same(self.view(self.env), self.view(self.twin))

    # ---- reset ----------------------------------------------------------------------------
    @rule(data=st.data(), start=st.sampled_from(["default", "positions", "extra option"]))
    def reset(self, data, start):
        # The first reset is seeded: an unseeded one draws from entropy, and the twin with it.
        seed = data.draw(st.integers(0, 2**32 - 1) if not self.started
                         else st.none() | st.integers(0, 2**32 - 1))
        options = None
        if start == "positions":
            options = {"positions": data.draw(positions_in(self.n, self.side))}
        elif start == "extra option":
            options = {"colour": "red"}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = self.both(lambda e: e.reset(seed=seed, options=options))
        if start == "extra option":
            assert any("colour" in str(w.message) for w in caught)
        core = self.core(self.env)
        if start == "positions":
            assert np.array_equal(core.positions, options["positions"])
        assert core.time == 0.0 and core.sim.steps == 0
        self.started = self.live = True
        self.check_reset(out)

    @rule(kind=st.sampled_from(sorted(BAD_POSITIONS)), seed=st.none() | st.integers(0, 99))
    def reset_bad_positions(self, kind, seed):
        options = {"positions": bad_positions(kind, self.n, self.side)}
        self.reject(*BAD_POSITIONS[kind], lambda e: e.reset(seed=seed, options=options))

    @rule(seed=st.none() | st.integers(0, 99))
    def reset_options_not_a_dict(self, seed):
        self.reject(TypeError, "options must be a dict",
                    lambda e: e.reset(seed=seed, options=[("positions", None)]))

    # ---- render and close -------------------------------------------------------------------
    @precondition(lambda self: self.started or self.own_errors_before_reset)
    @rule()
    def render(self):
        if self.render_mode is None:
            assert self.env.render() is None
        elif not self.started:
            self.reject(RuntimeError, "before reset", lambda e: e.render())
        else:
            frame = self.env.render()
            assert frame.shape == FRAME and frame.dtype == np.uint8

    @rule()
    def close(self):
        # close() releases the viewer only: the env stays usable, reset or not.
        self.both(lambda e: e.close())

    @precondition(lambda self: self.has_state and (self.started or self.own_errors_before_reset))
    @rule()
    def state(self):
        if not self.started:
            self.reject(RuntimeError, "before reset", lambda e: e.state())
            return
        assert self.both(lambda e: e.state()) in self.core(self.env).state_space


# ---- PettingZoo ParallelEnv ------------------------------------------------------------------
class ParallelEnvMachine(ShellMachine):
    def make(self, scenario, kwargs):
        return tocc_env.parallel_env(scenario, **kwargs)

    def view(self, env):
        return {"agents": list(env.agents), **super().view(env)}

    def check_reset(self, out):
        obs, infos = out
        env = self.env
        assert env.agents == env.possible_agents
        assert list(obs) == list(infos) == env.possible_agents
        for a in env.agents:
            assert obs[a] in env.observation_space(a)

    def actions(self, data) -> dict[str, np.ndarray]:
        saturate = self.env.scenario.saturate
        return {a: data.draw(actions_in((2,), saturate)) for a in self.env.possible_agents}

    @rule(data=st.data())
    def step(self, data):
        actions = self.actions(data)
        refused = self.refused_step()
        if refused:
            self.reject(*refused, lambda e: e.step(actions))
            return
        env, before = self.env, self.env.sim.steps
        obs, rewards, terms, truncs, infos = self.both(lambda e: e.step(actions))
        sc = env.scenario
        assert env.sim.steps == before + 1 and env.time == env.sim.steps * sc.step_period
        ended = env.sim.steps >= sc.max_steps
        assert list(obs) == list(rewards) == list(terms) == list(truncs) == env.possible_agents
        assert not any(terms.values()) and all(t == ended for t in truncs.values())
        assert all(np.isfinite(r) for r in rewards.values())
        assert all(obs[a] in env.observation_space(a) for a in obs)
        assert all(set(i) >= {"mass", "centroid", "cost", "accident_id"} for i in infos.values())
        assert env.agents == ([] if ended else env.possible_agents)
        self.live = not ended

    @rule(data=st.data(), kind=st.sampled_from(sorted(BAD_ACTIONS)))
    def step_bad_action(self, data, kind):
        actions = self.actions(data)
        victim = data.draw(st.sampled_from(self.env.possible_agents))
        if kind == "outside" and not self.env.scenario.saturate:
            kind = "nan"   # an unbounded space has no outside
        actions[victim] = bad_action(kind, actions[victim])
        self.reject(*(self.refused_step() or (BAD_ACTIONS[kind], victim)),
                    lambda e: e.step(actions))

    @rule(data=st.data(), kind=st.sampled_from(["missing", "unknown", "misspelt", "list"]))
    def step_bad_agents(self, data, kind):
        actions: Any = self.actions(data)
        victim = data.draw(st.sampled_from(self.env.possible_agents))
        expected: tuple[type[Exception], str] = (ValueError, victim)
        if kind == "missing":
            del actions[victim]
        elif kind == "unknown":
            actions["robot_99"] = actions[victim]
            expected = (ValueError, "robot_99")
        elif kind == "misspelt":
            actions[victim.replace("robot", "robto")] = actions.pop(victim)
            expected = (ValueError, "did you mean")
        else:
            actions = list(actions.values())
            expected = (TypeError, "must be a dict")
        self.reject(*(self.refused_step() or expected), lambda e: e.step(actions))

    @rule(data=st.data())
    def spaces(self, data):
        env = self.env
        agent = data.draw(st.sampled_from(env.possible_agents))
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        for call in ("observation_space", "action_space"):
            self.reject(ValueError, "unknown agent", lambda e, c=call: getattr(e, c)("robot_99"))

    @rule(data=st.data())
    def add_accident(self, data):
        site = (data.draw(st.floats(0.0, self.side)), data.draw(st.floats(0.0, self.side)))
        if not self.started:
            self.reject(RuntimeError, "before reset", lambda e: e.add_accident(site))
            return
        record = self.both(lambda e: e.add_accident(site))
        assert record.position == site and record.time == self.env.time

    @rule(kind=st.sampled_from(["outside", "nan", "three", "number"]))
    def add_accident_bad(self, kind):
        side = self.side
        site = {"outside": (side / 2, -1.0), "nan": (np.nan, 1.0), "three": (1.0, 1.0, 1.0),
                "number": 3.0}[kind]
        expected = (TypeError, "pair") if kind == "number" else (ValueError, "accident position")
        if not self.started:
            expected = (RuntimeError, "before reset")
        self.reject(*expected, lambda e: e.add_accident(site))


# ---- PettingZoo AEC form ---------------------------------------------------------------------
class AECMachine(ShellMachine):
    """The AEC form: agents act one after the other. A bad action must be refused when it is
    given, not later when the last agent's turn runs the parallel step.

    Before the first reset, PettingZoo's order-enforcing wrapper answers for the env (with
    errors of its own), and it counts a refused reset as a reset: those calls are left out.
    """

    own_errors_before_reset = False

    def make(self, scenario, kwargs):
        return tocc_env.env(scenario, **kwargs)

    def core(self, env):
        return env.unwrapped

    def view(self, env):
        turns = ({"aec_agents": list(env.agents), "selected": env.agent_selection}
                 if self.started else {})   # the wrapper refuses to show them before reset
        return {**turns, "agents": list(env.unwrapped.agents), **super().view(env)}

    def check_reset(self, out):
        env = self.env
        assert out is None and env.agent_selection == env.possible_agents[0]
        assert env.agents == env.possible_agents

    def selected(self) -> tuple[str, bool]:
        """Whose turn it is, and whether that agent is already truncated."""
        env = self.env
        agent = env.agent_selection
        return agent, env.terminations[agent] or env.truncations[agent]

    @precondition(lambda self: self.started and self.env.agents)
    @rule(data=st.data())
    def step(self, data):
        _, dead = self.selected()
        action = None if dead else data.draw(actions_in((2,), self.core(self.env).scenario.saturate))
        self.both(lambda e: e.step(action))
        if self.env.agents:
            obs, reward, term, _, _ = self.both(lambda e: e.last())
            assert np.isfinite(reward) and not term
            assert obs in self.env.observation_space(self.env.agent_selection)

    @precondition(lambda self: self.started and self.env.agents and not self.selected()[1])
    @rule(data=st.data(), kind=st.sampled_from(sorted(BAD_ACTIONS)))
    def step_bad_action(self, data, kind):
        agent, _ = self.selected()
        saturate = self.core(self.env).scenario.saturate
        if kind == "outside" and not saturate:
            kind = "inf"
        action = bad_action(kind, data.draw(actions_in((2,), saturate)))
        self.reject(BAD_ACTIONS[kind], agent, lambda e: e.step(action))


# ---- Gymnasium env ---------------------------------------------------------------------------
class GymEnvMachine(ShellMachine):
    """``CoverageEnv`` itself (``gymnasium.make`` adds wrappers with errors of their own)."""

    has_state = False

    def make(self, scenario, kwargs):
        return CoverageEnv(scenario, **kwargs)

    @initialize(world=worlds(rewards=("team",)), first=FIRST_RESET)
    def build(self, world, first):
        super().build(world, first)

    def check_reset(self, out):
        obs, infos = out
        assert obs in self.env.observation_space
        assert infos["centroid"].shape == (self.n, 2)

    @rule(data=st.data())
    def step(self, data):
        action = data.draw(actions_in((self.n, 2), self.env.scenario.saturate))
        refused = self.refused_step()
        if refused:
            self.reject(*refused, lambda e: e.step(action))
            return
        obs, reward, term, trunc, info = self.both(lambda e: e.step(action))
        sc = self.env.scenario
        assert obs in self.env.observation_space and np.isfinite(reward) and not term
        assert trunc == (self.env.sim.steps >= sc.max_steps)
        assert reward == -info["time_cost"] / 1e4
        self.live = not trunc

    @rule(data=st.data(), kind=st.sampled_from(sorted(BAD_ACTIONS) + ["rows"]))
    def step_bad_action(self, data, kind):
        good = data.draw(actions_in((self.n, 2), self.env.scenario.saturate))
        robot = data.draw(st.integers(0, self.n - 1))
        if kind == "outside" and not self.env.scenario.saturate:
            kind = "inf"
        if kind == "rows":
            action, expected = good[:-1], (ValueError, "shape")
        elif kind in ("long", "scalar", "text"):
            action, expected = bad_action(kind, good[0]), (BAD_ACTIONS[kind], "the team")
        else:
            action = good.copy()
            action[robot] = bad_action(kind, good[robot])
            expected = (ValueError, f"robot_{robot}")
        self.reject(*(self.refused_step() or expected), lambda e: e.step(action))


# ---- Gymnasium vector env --------------------------------------------------------------------
class VectorEnvMachine(RuleBasedStateMachine):
    def __init__(self):
        super().__init__()
        self.env = self.twin = None
        self.started = False
        self.ended = np.zeros(0, dtype=bool)   # truncated and not yet reset, per env

    @initialize(world=worlds(rewards=("team",)), count=st.integers(1, 3),
                mode=st.sampled_from(list(AutoresetMode)), first=FIRST_RESET)
    def build(self, world, count, mode, first):
        scenario, kwargs = world
        self.env, self.twin = (CoverageVectorEnv(count, scenario, autoreset_mode=mode, **kwargs)
                               for _ in range(2))
        self.count, self.n, self.mode = count, self.env.sim.n, mode
        self.render_mode = kwargs["render_mode"]
        self.side = self.env.sim.scenario.side
        self.ended = np.zeros(count, dtype=bool)
        if first is not None:
            assert self.both(lambda e: e.reset(seed=first))[0] in self.env.observation_space
            self.started = True

    both = ShellMachine.both
    reject = ShellMachine.reject

    def view(self, env) -> dict[str, Any]:
        return {"rngs": [g.bit_generator.state for g in env.np_random],
                "worlds": [sim_view(env.sim.world(b)) for b in range(self.count)]}

    @invariant()
    def matches_twin(self):
        if self.started:
            assert same(self.view(self.env), self.view(self.twin))

    @rule(data=st.data(), start=st.sampled_from(["default", "shared", "per env"]))
    def reset(self, data, start):
        # The first reset seeds every env: others would start from entropy.
        partial = self.started and data.draw(st.booleans())
        mask = data.draw(hnp.arrays(np.bool_, self.count).filter(np.any)) if partial else None
        seed: Any = data.draw(st.integers(0, 2**31) if not self.started
                              else st.none() | st.integers(0, 2**31) | st.lists(
                                  st.none() | st.integers(0, 99), min_size=self.count,
                                  max_size=self.count))
        options: dict[str, Any] = {} if mask is None else {"reset_mask": mask}
        if start == "shared":
            options["positions"] = data.draw(positions_in(self.n, self.side))
        elif start == "per env":
            options["positions"] = np.stack([data.draw(positions_in(self.n, self.side))
                                             for _ in range(self.count)])
        obs, infos = self.both(lambda e: e.reset(seed=seed, options=options))
        assert obs in self.env.observation_space
        chosen = np.ones(self.count, dtype=bool) if mask is None else mask
        assert np.array_equal(infos["_time_cost"], chosen)
        self.ended[chosen] = False
        self.started = True

    @rule(kind=st.sampled_from(["mask shape", "mask dtype", "mask empty", "positions",
                                "ragged positions", "seed count", "bad seed"]))
    def reset_invalid(self, kind):
        c, n = self.count, self.n
        seed: Any = None
        options: dict[str, Any] = {}
        expected: tuple[type[Exception], str] = (ValueError, "mask")
        if kind == "mask shape":
            options["reset_mask"] = np.ones(c + 1, dtype=bool)
        elif kind == "mask dtype":
            options["reset_mask"] = np.ones(c, dtype=np.int64)
        elif kind == "mask empty":
            options["reset_mask"] = np.zeros(c, dtype=bool)
        elif kind == "positions":
            p = np.full((c, n, 2), self.side / 2)
            p[-1, 0, 1] = -1.0
            options["positions"], expected = p, (ValueError, f"env {c - 1}")
        elif kind == "ragged positions":
            options["positions"] = bad_positions("ragged", n, self.side)
            expected = (TypeError, "array of numbers")
        elif kind == "seed count":
            seed, expected = [0] * (c + 1), (ValueError, "one entry per env")
        else:
            # gymnasium's own seeding error; no env may be reseeded before it is raised.
            seed, expected = [7] * (c - 1) + [-1], (gym_error.Error, "Seed")
        self.reject(*expected, lambda e: e.reset(seed=seed, options=options))

    @rule(data=st.data())
    def step(self, data):
        actions = data.draw(actions_in((self.count, self.n, 2), self.env.sim.scenario.saturate))
        if not self.started:
            self.reject(RuntimeError, "before reset", lambda e: e.step(actions))
            return
        if self.mode is AutoresetMode.DISABLED and self.ended.any():
            self.reject(RuntimeError, "reached the horizon", lambda e: e.step(actions))
            return
        # The action of an env being auto-reset is ignored: NaN there must not be refused.
        ignored = actions.copy()
        ignored[self.ended] = np.nan
        out = self.env.step(ignored)
        twin_out = self.twin.step(actions)
        assert same(out, twin_out)
        obs, rewards, terms, truncs, infos = out
        assert obs in self.env.observation_space and rewards.shape == (self.count,)
        assert np.isfinite(rewards).all() and not terms.any()
        assert not truncs[self.ended].any() and (rewards[self.ended] == 0).all()
        if self.mode is AutoresetMode.SAME_STEP:
            assert np.array_equal(infos.get("_final_obs", np.zeros(self.count, bool)), truncs)
        self.ended = (np.zeros(self.count, dtype=bool) if self.mode is AutoresetMode.SAME_STEP
                      else truncs.copy())

    @rule(data=st.data(), kind=st.sampled_from(["nan", "inf", "outside", "shape", "text"]))
    def step_bad_action(self, data, kind):
        c, n = self.count, self.n
        saturate = self.env.sim.scenario.saturate
        actions: Any = data.draw(actions_in((c, n, 2), saturate))
        live = np.flatnonzero(~self.ended)
        # step() checks, in order: reset done, shape and type, DISABLED envs left ended, values
        # (those of envs being auto-reset are ignored).
        if not self.started:
            expected: tuple[type[Exception], str] = (RuntimeError, "before reset")
        elif kind == "shape":
            expected = (ValueError, "shape")
        elif kind == "text":
            expected = (TypeError, "numbers")
        elif self.mode is AutoresetMode.DISABLED and self.ended.any():
            expected = (RuntimeError, "reached the horizon")
        elif live.size == 0:
            return   # every env is being auto-reset: no action is read
        if kind == "shape":
            actions = actions[:, :-1]
        elif kind == "text":
            actions = "stay"
        else:
            if kind == "outside" and not saturate:
                kind = "nan"   # an unbounded space has no outside
            b = int(data.draw(st.sampled_from(live if live.size else range(c))))
            i = data.draw(st.integers(0, n - 1))
            actions[b, i, 1] = {"nan": np.nan, "inf": -np.inf, "outside": -1.5}[kind]
            if self.started and not (self.mode is AutoresetMode.DISABLED and self.ended.any()):
                expected = (ValueError, f"env {b} robot_{i}")
        self.reject(*expected, lambda e: e.step(actions))

    @rule()
    def render(self):
        if self.render_mode is None:
            assert self.env.render() is None
        elif not self.started:
            self.reject(RuntimeError, "before reset", lambda e: e.render())
        else:
            frames = self.env.render()
            assert len(frames) == self.count and all(f.shape == FRAME for f in frames)

    @rule()
    def close(self):
        # Nothing to release (no viewer): the envs stay usable, as the single env's do.
        self.both(lambda e: e.close())


# ---- the machines as tests -------------------------------------------------------------------
TestParallelEnv = ParallelEnvMachine.TestCase
TestParallelEnv.settings = MACHINE
TestAECEnv = AECMachine.TestCase
TestAECEnv.settings = settings(MACHINE, max_examples=15)
TestGymEnv = GymEnvMachine.TestCase
TestGymEnv.settings = MACHINE
TestVectorEnv = VectorEnvMachine.TestCase
TestVectorEnv.settings = settings(MACHINE, max_examples=20)


# ---- regressions: one test per bug the machines found ------------------------------------------
TINY = Scenario(speeds=(4.0, 6.0, 8.0), resolution=16, dt=DT, horizon=4 * DT)
OUTSIDE = {"positions": np.full((3, 2), -1.0)}


@pytest.mark.parametrize("make", [tocc_env.parallel_env, CoverageEnv], ids=["parallel", "gym"])
def test_refused_reset_leaves_the_generator(make):
    # A refused seeded reset used to reseed the env before its options were checked.
    env, twin = make(TINY), make(TINY)
    env.reset(seed=1)
    twin.reset(seed=1)
    with pytest.raises(ValueError, match="outside Q"):
        env.reset(seed=5, options=OUTSIDE)
    env.reset()
    twin.reset()
    assert np.array_equal(env.positions, twin.positions)


@pytest.mark.parametrize("make", [tocc_env.parallel_env, CoverageEnv], ids=["parallel", "gym"])
def test_reset_options_must_be_a_dict(make):
    # A list of pairs used to be read as unknown option names, and a string indexed by key.
    with pytest.raises(TypeError, match="options must be a dict"):
        make(TINY).reset(seed=0, options=[("positions", OUTSIDE["positions"])])


def test_gym_step_after_the_horizon_says_the_episode_is_over():
    env = CoverageEnv(TINY)
    env.reset(seed=0)
    for _ in range(TINY.max_steps):
        env.step(np.zeros((3, 2), np.float32))
    with pytest.raises(RuntimeError, match="episode is over"):   # it said "before reset()"
        env.step(np.zeros((3, 2), np.float32))


def test_aec_refuses_a_bad_action_when_given_and_carries_on():
    # The AEC form used to keep a bad action until the last agent's turn, which then failed at
    # every try until reset.
    env, twin = tocc_env.env(TINY), tocc_env.env(TINY)
    env.reset(seed=0)
    twin.reset(seed=0)
    with pytest.raises(ValueError, match="robot_0"):
        env.step(np.array([np.nan, 0.0], np.float32))
    assert env.agent_selection == "robot_0"
    for _ in TINY.speeds:
        for e in (env, twin):
            e.step(np.array([0.5, -0.5], np.float32))
    assert np.array_equal(env.unwrapped.positions, twin.unwrapped.positions)
    assert env.unwrapped.time == TINY.step_period


def test_vector_bad_seed_reseeds_no_env():
    # A bad seed late in the list used to come after the envs before it were reseeded.
    envs = CoverageVectorEnv(3, TINY)
    envs.reset(seed=0)
    before = [g.bit_generator.state for g in envs.np_random]
    with pytest.raises(gym_error.Error, match="Seed"):
        envs.reset(seed=[7, 8, -1])
    assert [g.bit_generator.state for g in envs.np_random] == before


def test_vector_positions_that_are_not_numbers_raise_type_error():
    # numpy's own "inhomogeneous shape" ValueError used to come out instead.
    with pytest.raises(TypeError, match="array of numbers"):
        CoverageVectorEnv(2, TINY).reset(seed=0, options={"positions": [[1.0, 2.0], [3.0]]})
