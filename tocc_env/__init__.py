"""tocc_env: time-optimal coverage control of heterogeneous robot teams in a moving risk field.

An implementation of Sun et al., "Fixed-Time Coverage Control of Mobile Robot Networks Considering
the Time Cost Metric" (Sensors 2022) as PettingZoo and Gymnasium environments.

- :func:`parallel_env` / :func:`env`: the multi-robot PettingZoo env (parallel / AEC);
- ``gymnasium.make("tocc_env/Coverage-v0")``: the centralized Gymnasium env, and
  ``gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=B)`` its natively batched vector env;
- :mod:`tocc_env.scenarios`: presets (``paper()``, ``randomized()``), :class:`Scenario`;
- :mod:`tocc_env.metrics`: cells, H_t and response times of any configuration.
"""

from __future__ import annotations

from typing import Any

import gymnasium

from tocc_env import metrics, scenarios
from tocc_env.gym_env import CoverageEnv
from tocc_env.observation import ObservationLayout
from tocc_env.parallel_env import TOCCParallelEnv, aec_env
from tocc_env.risk import RiskObject
from tocc_env.scenario import Scenario
from tocc_env.scenarios import RandomizedFamily
from tocc_env.vector_env import CoverageVectorEnv

__all__ = ["CoverageEnv", "CoverageVectorEnv", "ObservationLayout", "RandomizedFamily",
           "RiskObject", "Scenario", "TOCCParallelEnv", "env", "metrics", "parallel_env",
           "scenarios"]
__version__ = "0.1.0"


def parallel_env(scenario: str | Scenario | RandomizedFamily = "paper",
                 render_mode: str | None = None, **overrides: Any) -> TOCCParallelEnv:
    """The PettingZoo ParallelEnv (see :class:`TOCCParallelEnv` for every option)."""
    return TOCCParallelEnv(scenario, render_mode, **overrides)


def env(scenario: str | Scenario | RandomizedFamily = "paper", render_mode: str | None = None,
        **overrides: Any):
    """The same env in PettingZoo's AEC form (agents act one after the other)."""
    return aec_env(parallel_env(scenario, render_mode, **overrides))


if "tocc_env/Coverage-v0" not in gymnasium.registry:
    gymnasium.register(id="tocc_env/Coverage-v0", entry_point="tocc_env.gym_env:CoverageEnv",
                       vector_entry_point="tocc_env.vector_env:CoverageVectorEnv",
                       disable_env_checker=False)
