"""Analytic policies for tocc_env: the paper's fixed-time controller, Lloyd, a greedy heuristic,
and a centralized privileged planner.

Every policy follows :class:`tocc_env.policy.Policy`: built from the scenario it will run on plus
its own parameters, ``reset()`` at the start of an episode, then ``actions = policy(observations)``
on the ParallelEnv's dicts. They act from the same local observations as the learned agents,
except ``"planner"`` (:class:`PlannerController`), which is privileged: it also reads the whole
density field and its known future from the scenario, and says so (``policy.privileged``).

>>> from tocc_env import scenarios
>>> policy = make_policy("fixed_time", scenarios.paper())
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

from baselines.fixed_time import (
    FixedTimeBounds,
    FixedTimeController,
    FixedTimeGains,
    fixed_time_bounds,
)
from baselines.greedy import GreedyCentroidController
from baselines.lloyd import LloydController
from baselines.planner import PlannerController
from tocc_env._validation import check_keys
from tocc_env.policy import Policy, RandomPolicy, StillPolicy
from tocc_env.scenario import Scenario

__all__ = ["POLICIES", "FixedTimeBounds", "FixedTimeController", "FixedTimeGains",
           "GreedyCentroidController", "LloydController", "PlannerController", "fixed_time_bounds",
           "make_policy"]

POLICIES: dict[str, Callable[..., Policy]] = {
    "fixed_time": partial(FixedTimeController, mode="robust"),
    "fixed_time_paper": partial(FixedTimeController, mode="paper"),
    "lloyd": LloydController,
    "greedy": GreedyCentroidController,
    "planner": PlannerController,
    "random": RandomPolicy,
    "still": StillPolicy,
}


def make_policy(name: str, scenario: Scenario, **kwargs: Any) -> Policy:
    """The policy registered as ``name`` (see :data:`POLICIES`), built for ``scenario``.

    ``"fixed_time_paper"`` is unsaturated: it needs ``scenario.replace(saturate=False)``.
    """
    if name not in POLICIES:
        check_keys({name: None}, POLICIES, "policy")
    return POLICIES[name](scenario, **kwargs)
