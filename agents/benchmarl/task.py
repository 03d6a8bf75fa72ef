"""The ``tocc`` environment for BenchMARL: tasks ``paper`` and ``randomized``.

Build a task from its YAML file (``conf/tocc/<task>.yaml`` beside this module), optionally
changing fields, and hand it to BenchMARL's ``Experiment`` like any of BenchMARL's own tasks::

    from agents.benchmarl.task import TOCCTask
    task = TOCCTask.PAPER.get_from_yaml()                     # or TOCCTask.RANDOMIZED
    task = TOCCTask.RANDOMIZED.get_task({"n_robots": 8, "reward": "marginal"})

Needs the ``benchmarl`` extra.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from benchmarl.environments.common import Task, TaskClass
from benchmarl.utils import DEVICE_TYPING, _read_yaml_config
from torchrl.data import Composite
from torchrl.envs import EnvBase

from tocc_env._validation import check_keys
from tocc_env.parallel_env import resolve_scenario
from tocc_env.scenario import Scenario
from tocc_env.scenarios import RandomizedFamily

CONF_DIR = Path(__file__).resolve().parent / "conf"
ENV_NAME = "tocc"
BACKENDS = ("pettingzoo", "native")
# Fields that go to the env's constructor; every other field (but backend and n_robots) is a
# scenario field.
_ENV_KEYS = ("reward", "reward_scale", "n_neighbors", "risk_patch")


@dataclass
class PaperConfig:
    """Options of the ``tocc/paper`` task: the env's options (see ``conf/tocc/paper.yaml``).

    ``backend`` picks the TorchRL env: ``"pettingzoo"`` wraps one ``tocc_env.parallel_env`` per
    world in TorchRL's ``PettingZooWrapper`` (BenchMARL batches them in a ``SerialEnv``);
    ``"native"`` is ``tocc_env.torchrl.CoverageTorchEnv``, all worlds in one batched env.
    """

    reward: str = "team"
    reward_scale: float = 1e4
    n_neighbors: int = 4
    risk_patch: int = 0
    frame_skip: int = 10
    horizon: float = 60.0
    resolution: int = 100
    accident_rate: float = 0.0
    backend: str = "native"


@dataclass
class RandomizedConfig(PaperConfig):
    """Options of the ``tocc/randomized`` task: a team of ``n_robots`` in a world drawn anew at
    every reset, and the env's options as in :class:`PaperConfig`."""

    n_robots: int = 4


def task_config(task: str, config: dict[str, Any]) -> dict[str, Any]:
    """``config`` completed with the task's defaults, or an error naming a wrong key or backend."""
    schema = {"paper": PaperConfig, "randomized": RandomizedConfig}
    if task not in schema:
        raise ValueError(f"unknown tocc task {task!r}; allowed: {sorted(schema)}")
    check_keys(config, [f.name for f in dataclasses.fields(schema[task])], f"tocc/{task} task config")
    full = dataclasses.asdict(schema[task](**config))
    if full["backend"] not in BACKENDS:
        raise ValueError(f"tocc/{task} backend must be one of {list(BACKENDS)}, "
                         f"got {full['backend']!r}")
    return full


def task_scenario(task: str, config: dict[str, Any]) -> Scenario | RandomizedFamily:
    """The scenario (``paper``) or family (``randomized``) a task's worlds come from."""
    full = task_config(task, config)
    changes = {k: v for k, v in full.items() if k not in (*_ENV_KEYS, "backend", "n_robots")}
    if task == "randomized":
        return RandomizedFamily(full["n_robots"], changes)
    return resolve_scenario("paper", changes)


def env_options(config: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of the env's constructor among a task's config."""
    return {k: config[k] for k in _ENV_KEYS if k in config}


def make_env_fun(task: str, config: dict[str, Any], num_envs: int, seed: int | None,
                 device: DEVICE_TYPING) -> Callable[[], EnvBase]:
    """A factory of the task's TorchRL env: ``num_envs`` batched worlds for the ``native`` backend,
    one world (which BenchMARL batches itself) for ``pettingzoo``."""
    full = task_config(task, config)
    scenario, options = task_scenario(task, full), env_options(full)
    if full["backend"] == "native":
        def native() -> EnvBase:
            from tocc_env.torchrl import CoverageTorchEnv
            return CoverageTorchEnv(scenario, num_envs=num_envs, seed=seed, device=device, **options)
        return native
    # BenchMARL calls the factory once per world of its SerialEnv: a shared seed would start every
    # world of the batch from the same positions, so each call takes the next seed.
    seeds = itertools.count(0 if seed is None else seed)

    def wrapped() -> EnvBase:
        from torchrl.envs import PettingZooWrapper
        from torchrl.envs.utils import MarlGroupMapType

        import tocc_env
        return PettingZooWrapper(tocc_env.parallel_env(scenario, **options), return_state=True,
                                 group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, use_mask=False,
                                 categorical_actions=False, seed=next(seeds), device=device)
    return wrapped


class TOCCTaskClass(TaskClass):
    """A tocc task for BenchMARL's ``Experiment``: one group ``"agents"`` of all robots.

    Continuous actions only (each robot's velocity as a fraction of its top speed, in [−1, 1]²);
    observations ``("agents", "observation")`` are the env's per-robot vectors, the global
    ``"state"`` (positions, speeds, centroids, masses, dispatched flags, time) feeds centralized
    critics; no action mask, no info entries.
    """

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: DEVICE_TYPING) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("tocc tasks have continuous actions only")
        return make_env_fun(self.name.lower(), self.config, num_envs, seed, device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        scenario = task_scenario(self.name.lower(), self.config)
        if isinstance(scenario, RandomizedFamily):
            scenario = scenario.sample(np.random.default_rng(0))   # every draw has the same length
        return scenario.max_steps

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != "observation":
                    del spec[(group, key)]
        if "state" in spec:
            del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched
        return Composite({"state": spec["state"].clone()}) if "state" in spec else None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


class TOCCTask(Task):
    """The tocc tasks: ``PAPER`` (the paper's scenario) and ``RANDOMIZED`` (a new world at every
    reset, ``n_robots`` robots). ``get_from_yaml()`` reads ``conf/tocc/<task>.yaml`` of this
    package; ``get_task(config)`` takes the YAML's fields, missing ones at their defaults."""

    PAPER = None
    RANDOMIZED = None

    @staticmethod
    def associated_class() -> type[TOCCTaskClass]:
        return TOCCTaskClass

    def get_task(self, config: dict[str, Any] | None = None) -> TOCCTaskClass:
        if config is None:
            return self.get_from_yaml()
        return TOCCTaskClass(name=self.name, config=task_config(self.name.lower(), config))

    def get_from_yaml(self, path: str | None = None) -> TOCCTaskClass:
        # BenchMARL's own loader reads its package's conf folder; ours live beside this module.
        file = Path(path) if path else CONF_DIR / ENV_NAME / f"{self.name.lower()}.yaml"
        return self.get_task(dict(_read_yaml_config(str(file))))
