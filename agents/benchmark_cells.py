"""What ``tocc benchmark`` runs: policy and scenario names, and the cells they make.

A *cell* is one episode: (policy, scenario, start seed). A policy name is an analytic baseline
(:data:`baselines.POLICIES`), a shipped agent (``agents/models/<name>.zip``), or the path of a
checkpoint made elsewhere (:mod:`agents.checkpoints`), which loads only when trusted. A name that is
none of these is an error naming the allowed ones: a script asking for a policy must not get a
benchmark without it.

A scenario name is a base (``paper``, ``randomized-<seed>[-n<N>]``) with optional real-robot
modifiers after ``+`` (``paper+r1+barrier``, see :func:`scenario_by_name`); such scenarios form
the group ``"robots"``. A cell that a policy or a scenario refuses (the planner on failures, the
unsaturated fixed-time controller on unicycles, accidents on unicycles) is left out with a note,
not run as an error.
"""

from __future__ import annotations

import difflib
import functools
import hashlib
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tocc_env.maps import MAPS
from tocc_env.policy import Policy, RandomPolicy, StillPolicy
from tocc_env.scenario import Scenario
from tocc_env.scenarios import get, paper, randomized, randomized_obstacles

HELDOUT_SEED_BASE = 10_000
ANALYTIC_POLICIES = ("random", "still", "lloyd", "fixed_time", "greedy", "planner")
# The policy whose greedy → planner gap the table reports each policy's share of.
GAP_FROM, GAP_TO = "greedy", "planner"
REFERENCE_POLICY = "fixed_time"
# The paper-mode fixed-time controller is unsaturated (inputs of hundreds of m/s); it can only run
# where the env lets robots exceed v_i, so its rows are a different physical system (marked so).
SCENARIO_CHANGES: dict[str, dict[str, Any]] = {"fixed_time_paper": {"saturate": False}}
# Bump when a row's content changes meaning, so old results files are recomputed, not reused.
ROW_FORMAT = 1
ACCIDENT_SUFFIX = "+accidents"
DEFAULT_HELDOUT = 4
# Worlds with obstacles: the three maps and held-out randomized obstacle worlds, their own group.
OBSTACLE_GROUP = "obstacles"
OBSTACLE_SCENARIOS = (*MAPS, "obstacles-10000", "obstacles-10001", "obstacles-10002")
# Real-robot variants (scenario_by_name's modifiers): their own group, compared with their base.
ROBOT_GROUP = "robots"
ROBOT_SCENARIOS = ("paper+unicycle", "paper+r1", "paper+r1+barrier", "paper+range", "paper+fail30",
                   "randomized-10000-n32+r1", "randomized-10000-n32+r1+barrier")
# What the "range" modifier sets: sensing and communication radii, m.
RANGE_SENSING, RANGE_COMM = 15.0, 30.0
ROBOT_MODIFIERS = ("unicycle", "r<radius>", "barrier", "range", "sense<R>", "comm<r>", "fail<t>")
# Scenario fields the modifiers set (rows of scenarios with any of them carry the robot columns).
ROBOT_FIELDS = ("dynamics", "max_turn_rate", "robot_radius", "safety", "sensing_radius",
                "comm_radius", "failures", "failure_rate")
_BUILTIN: dict[str, Callable[[Scenario], Policy]] = {"random": RandomPolicy, "still": StillPolicy}


@dataclass(frozen=True)
class Cell:
    """One episode to run: ``policy`` on ``scenario`` (already modified) from ``seed``.

    ``trust`` carries the user's ``--trust-checkpoints`` decision to the worker process that builds
    the policy; it does not change the row, so it is not part of :attr:`config`.
    """

    policy: str
    scenario_name: str
    group: str
    scenario: Scenario
    seed: int
    model: str = ""   # fingerprint of an agent's files: a retrained model is a new config
    trust: bool = False

    @property
    def config(self) -> str:
        """Hash of everything that determines the row except the seed (the policy cache key too)."""
        body = json.dumps({"policy": self.policy, "scenario": self.scenario.to_dict(),
                           "model": self.model, "format": ROW_FORMAT}, sort_keys=True, default=str)
        return hashlib.sha256(body.encode()).hexdigest()[:12]

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.policy, self.scenario_name, self.seed)


_RANDOMIZED = re.compile(r"randomized-(?P<seed>[0-9]+)(?:-n(?P<n>[0-9]+))?")
_OBSTACLES = re.compile(r"obstacles-(?P<seed>[0-9]+)(?:-n(?P<n>[0-9]+))?")
_NUMBER = r"(?P<x>[0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_VALUED = {kind: re.compile(kind + _NUMBER) for kind in ("r", "sense", "comm", "fail")}


def _base_scenario(name: str) -> tuple[str, Scenario]:
    if name == "paper":
        return "paper", paper()
    if name in MAPS:
        return OBSTACLE_GROUP, get(name)
    for pattern, draw in ((_RANDOMIZED, randomized), (_OBSTACLES, randomized_obstacles)):
        match = pattern.fullmatch(name)
        if not match:
            continue
        seed = int(match["seed"])
        group = ("held-out" if seed >= HELDOUT_SEED_BASE else "randomized")
        n = match["n"]
        if n is not None and int(n) < 1:
            raise ValueError(f"benchmark scenario {name!r}: a team needs at least 1 robot")
        world = draw(seed, n_robots=None if n is None else int(n))
        return (OBSTACLE_GROUP if draw is randomized_obstacles else group), world
    raise ValueError(f"unknown benchmark scenario {name!r}: use 'paper', 'randomized-<seed>' or "
                     f"'randomized-<seed>-n<N>' (held-out seeds are ≥ {HELDOUT_SEED_BASE}), a map "
                     f"({', '.join(map(repr, MAPS))}) or 'obstacles-<seed>[-n<N>]' (a randomized "
                     f"obstacle world), optionally with real-robot modifiers after '+' "
                     f"({', '.join(ROBOT_MODIFIERS)})")


def _modifier(name: str, text: str, base: Scenario) -> dict[str, Any]:
    """The scenario fields one modifier sets."""
    if text == "unicycle":
        return {"dynamics": "unicycle"}
    if text == "barrier":
        return {"safety": "barrier"}
    if text == "range":
        return {"sensing_radius": RANGE_SENSING, "comm_radius": RANGE_COMM}
    for kind, pattern in _VALUED.items():
        match = pattern.fullmatch(text)
        if match:
            value = float(match["x"])
            if kind == "r":
                return {"robot_radius": value}
            if kind == "fail":
                # The fastest robot (the first of equals): the failure that costs the most cover.
                return {"failures": ((value, int(np.argmax(base.speeds_array))),)}
            return {f"{'sensing' if kind == 'sense' else 'comm'}_radius": value}
    raise ValueError(f"benchmark scenario {name!r}: unknown modifier {text!r}; allowed modifiers "
                     f"(after '+', any order, each at most once): {', '.join(ROBOT_MODIFIERS)}, "
                     f"e.g. 'paper+r1+barrier', 'paper+fail30', 'paper+sense20+comm40'")


def robot_modifiers(name: str) -> tuple[str, list[str]]:
    """``(base name, modifiers)`` of a scenario name: ``"paper+r1+barrier"`` → ``("paper",
    ["r1", "barrier"])`` (the modifiers are not checked here)."""
    base, *mods = name.split("+")
    return base, mods


def scenario_by_name(name: str) -> tuple[str, Scenario]:
    """``"paper"``, ``"randomized-<seed>"`` or ``"randomized-<seed>-n<N>"`` (a randomized world
    drawn from that seed with a team of N robots: large teams can be benchmarked), a map
    (``"warehouse"``, ``"campus"``, ``"harbour"``) or ``"obstacles-<seed>[-n<N>]"`` (a world of
    the randomized obstacle family; both in the group ``"obstacles"``) → (scenario group,
    scenario).

    Real-robot modifiers may follow the base, each after a ``+`` (any order, each at most once);
    the scenario then belongs to the group ``"robots"`` (:data:`ROBOT_GROUP`):

    - ``unicycle``: ``dynamics="unicycle"``;
    - ``r<radius>``: ``robot_radius`` in m (``r1``, ``r0.5``);
    - ``barrier``: ``safety="barrier"`` (needs ``r<radius>``);
    - ``range``: ``sensing_radius=15``, ``comm_radius=30`` m; ``sense<R>`` / ``comm<r>`` set one;
    - ``fail<t>``: the fastest robot (the first of equal top speeds) fails at ``t`` s.

    E.g. ``paper+r1+barrier``, ``paper+fail30``, ``randomized-10000-n32+r1``. An unknown or
    repeated modifier, or a combination the scenario refuses, raises ``ValueError``.
    """
    base_name, mods = robot_modifiers(name)
    group, scenario = _base_scenario(base_name)
    if not mods:
        return group, scenario
    changes: dict[str, Any] = {}
    seen: dict[str, str] = {}
    for text in mods:
        fields = _modifier(name, text, scenario)
        clash = [seen[f] for f in fields if f in seen]
        if clash:
            raise ValueError(f"benchmark scenario {name!r}: modifier {text!r} sets what "
                             f"{clash[0]!r} already set; give each modifier at most once")
        seen.update(dict.fromkeys(fields, text))
        changes.update(fields)
    if changes.get("safety") == "barrier" and "robot_radius" not in changes:
        raise ValueError(f"benchmark scenario {name!r}: 'barrier' keeps robots 2·radius apart and "
                         f"needs a radius modifier 'r<radius>' too, e.g. {base_name}+r1+barrier")
    try:
        return ROBOT_GROUP, scenario.replace(**changes)
    except ValueError as exc:
        raise ValueError(f"benchmark scenario {name!r}: {exc}") from None


def has_robot_fields(scenario: Scenario) -> bool:
    """Whether ``scenario`` sets any real-robot field away from its default (its rows then carry
    the robot columns: collisions, separation, filter and failure counts)."""
    return any(f in scenario.to_dict() for f in ROBOT_FIELDS)


def default_scenarios(heldout: int = DEFAULT_HELDOUT) -> list[str]:
    """The paper's scenario and ``heldout`` held-out randomized scenarios."""
    if heldout < 0:
        raise ValueError(f"heldout must be ≥ 0, got {heldout}")
    return ["paper"] + [f"randomized-{HELDOUT_SEED_BASE + k}" for k in range(heldout)]


@functools.lru_cache(maxsize=1)
def _model_listing() -> tuple[tuple[str, ...], str]:
    """(shipped agent names, why there are none); the agents need the optional 'rl' extra."""
    try:
        from agents.policies import list_models
    except ImportError as exc:
        return (), f"{type(exc).__name__}: {exc}"
    return tuple(list_models()), ""


def shipped_agents() -> tuple[str, ...]:
    """Names of the shipped agents that can be loaded here (none without the 'rl' extra)."""
    return _model_listing()[0]


def default_policies() -> list[str]:
    """Every analytic baseline and every shipped agent; the agents are left out, with a note on
    stderr, when their optional extra is missing (only this default list may skip a policy)."""
    models, why_none = _model_listing()
    if not models:
        print(f"note: no shipped agents benchmarked ({why_none or 'none in agents/models/'})",
              file=sys.stderr)
    return list(ANALYTIC_POLICIES) + list(models)


def known_policies() -> list[str]:
    """Every policy name the benchmark accepts besides checkpoint paths."""
    from baselines import POLICIES
    return list(dict.fromkeys([*ANALYTIC_POLICIES, *POLICIES, *shipped_agents()]))


def is_checkpoint_name(name: str) -> bool:
    """A policy name that is not a known policy but an existing path is a checkpoint (a file
    named like a policy is reached as ``./greedy``)."""
    from agents.checkpoints import is_checkpoint
    return name not in known_policies() and is_checkpoint(name)


def check_policy_names(policies: Sequence[str], *, trust_checkpoints: bool = False) -> None:
    """Raise ``ValueError`` for a name that is no known policy and no existing path (naming the
    allowed ones), and for a checkpoint path when ``trust_checkpoints`` is false."""
    known = known_policies()
    for name in policies:
        if name in known:
            continue
        if is_checkpoint_name(name):
            if not trust_checkpoints:
                raise ValueError(f"policy {name!r} is a checkpoint path; loading a checkpoint can "
                                 f"run code stored in it, so it needs --trust-checkpoints "
                                 f"(trust_checkpoints=True) if you trust this file")
            continue
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        why = _model_listing()[1]
        extra = f"; shipped agents need the 'rl' extra ({why})" if why else ""
        raise ValueError(f"unknown policy {name!r}{hint}: allowed: {', '.join(known)}, or the "
                         f"path of a checkpoint (with --trust-checkpoints){extra}")


def model_fingerprint(name: str) -> str:
    """A hash of an agent's files: a shipped agent's card (it changes with every training run) or
    every file of a checkpoint; "" for an analytic policy."""
    if name in shipped_agents():
        from agents.policies import MODELS_DIR
        return hashlib.sha256((MODELS_DIR / f"{name}.json").read_bytes()).hexdigest()[:12]
    if is_checkpoint_name(name):
        from agents.checkpoints import fingerprint
        return fingerprint(name)
    return ""


def build_policy(name: str, scenario: Scenario, *, trust: bool = False) -> Policy:
    """A policy by name: tocc_env's ``random``/``still``, a shipped agent, a baseline, or a
    checkpoint path (loaded only with ``trust=True``: loading it can run code)."""
    if name in _BUILTIN:
        return _BUILTIN[name](scenario)
    if name in shipped_agents():
        from agents.policies import load_policy
        return load_policy(name, scenario)
    if is_checkpoint_name(name):
        from agents.checkpoints import load_checkpoint
        return load_checkpoint(name, scenario, trust=trust)
    from baselines import make_policy
    return make_policy(name, scenario)


def make_cells(policies: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int], *,
               accident_rate: float = 0.0, overrides: dict[str, Any] | None = None,
               trust_checkpoints: bool = False,
               skipped: list[tuple[str, str, str]] | None = None) -> list[Cell]:
    """Every (policy, scenario, seed); with ``accident_rate`` > 0 each scenario also gets an
    accident variant ``<name>+accidents`` (same start seeds). Unknown names raise ``ValueError``
    (see :func:`check_policy_names`).

    A real-robot scenario may refuse a variant: unicycles take no accidents, and the unsaturated
    ``fixed_time_paper`` cannot drive unicycles. Those (policy, scenario) pairs are left out with a
    note on stderr, and appended to ``skipped`` as (policy or "*", scenario name, why) when given.
    """
    if accident_rate < 0 or not math.isfinite(accident_rate):
        raise ValueError(f"accident_rate must be a finite rate ≥ 0 (1/s), got {accident_rate}")
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ValueError(f"seeds must be distinct and non-empty, got {list(seeds)}")
    check_policy_names(policies, trust_checkpoints=trust_checkpoints)
    notes: list[tuple[str, str, str]] = []
    variants: list[tuple[str, str, Scenario]] = []
    for name in scenarios:
        group, base = scenario_by_name(name)
        base = base.replace(**(overrides or {}))
        variants.append((name, group, base))
        if accident_rate > 0:
            try:
                variants.append((name + ACCIDENT_SUFFIX, group,
                                 base.replace(accident_rate=accident_rate)))
            except ValueError as exc:
                if not has_robot_fields(base):
                    raise
                notes.append(("*", name + ACCIDENT_SUFFIX, str(exc)))
    models = {p: model_fingerprint(p) for p in policies}
    cells = []
    for p in policies:
        for name, group, sc in variants:
            try:
                changed = sc.replace(**SCENARIO_CHANGES.get(p, {}))
            except ValueError as exc:
                if not has_robot_fields(sc):
                    raise
                notes.append((p, name, str(exc)))
                continue
            cells += [Cell(p, name, group, changed, int(seed), models[p], trust_checkpoints)
                      for seed in seeds]
    for policy, name, why in notes:
        who = "every policy" if policy == "*" else policy
        print(f"note: {name} left out for {who}: {why}", file=sys.stderr)
    if skipped is not None:
        skipped += notes
    return cells
