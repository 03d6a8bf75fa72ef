"""``CoverageTorchEnv``: B coverage worlds as one natively batched TorchRL ``EnvBase``.

Optional extra (``pip install tocc-env[torchrl]``); ``import tocc_env`` does not import this
module. ``import torchrl`` below is absolute, so it is the real package, not this file.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium.utils import seeding
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from tocc_env._validation import as_action, check_actions, positive_int
from tocc_env.parallel_env import resolve_scenario
from tocc_env.scenario import Scenario, agent_names
from tocc_env.scenarios import RandomizedFamily
from tocc_env.vector_env import Worlds, coverage_worlds

__all__ = ["GROUP", "INFO_KEYS", "CoverageTorchEnv"]

GROUP = "agents"
# Per robot, as the ParallelEnv's infos; float32 like VMAS's and PettingZooWrapper's infos (ids
# and counts stay exact below 2**24).
INFO_KEYS = ("mass", "centroid", "cost", "time_cost", "rms_response_time", "dispatched",
             "accident_id", "accidents_reached")


class CoverageTorchEnv(EnvBase):
    """B worlds of :class:`~tocc_env.parallel_env.TOCCParallelEnv` in one TorchRL env.

    ## Description
    The multi-robot coverage env (see :class:`~tocc_env.parallel_env.TOCCParallelEnv` for the
    task) for B worlds at once, the way VMAS serves TorchRL: batch size ``[B]``, every robot in
    one group ``"agents"`` (BenchMARL's convention), and one step of all B worlds is one step of
    :class:`~tocc_env.vector_env.BatchedCoverageSim` (one partition call for every world), not B
    Python env steps. Scenarios with accidents run on
    :class:`~tocc_env.vector_env.CoverageSimLoop` (world by world) behind the same API.
    World b is bit-identical to a ``TOCCParallelEnv`` reset with seed ``seed + b`` and stepped
    with the same actions, through auto-resets.

    ## Action Spec
    ``("agents", "action")``: ``Bounded(-1, 1, (B, N, 2), float32)``, each robot's velocity
    command as a fraction of its top speed (norm clipped to 1); ``Unbounded`` with the scenario
    field ``saturate=False``. A wrong shape, NaN, inf or a value outside the box raises
    ``ValueError`` naming the world and robot (``"env 3 robot_1"``).

    ## Observation Spec
    - ``("agents", "observation")``: (B, N, D) float32, the ParallelEnv's per-robot vector
      (:class:`~tocc_env.observation.ObservationLayout`, ``env.layout``);
    - ``"state"``: (B, 7N + 1) float32, the ParallelEnv's ``state()`` for a centralized critic;
    - ``("agents", "info", key)``: float32, per robot: ``mass``, ``cost``, ``time_cost`` (H_t),
      ``rms_response_time``, ``dispatched``, ``accident_id`` (−1: covering),
      ``accidents_reached`` (B, N) and ``centroid`` (B, N, 2); the same keys and shapes as
      ``PettingZooWrapper`` gives for the ParallelEnv.

    ## Rewards
    ``("agents", "reward")``: (B, N, 1) float32, ``reward="team"`` (−H_t for every robot),
    ``"marginal"`` or ``"cell"``, divided by ``reward_scale`` (see the ParallelEnv).

    ## Episode End
    Nothing terminates. Every robot of a world is truncated at the horizon
    (``env.max_steps`` steps): ``("agents", "truncated"|"done")`` (B, N, 1) and the root
    ``truncated``/``done`` (B, 1) turn True, ``terminated`` stays False. TorchRL's rollouts and
    collectors then reset that world through the ``"_reset"`` mask (root (B, 1) or
    ``("agents", "_reset")``); a world stepped past its horizon without a reset runs on and stays
    truncated.

    ## Seeding
    ``set_seed(s)`` (also ``seed=s`` here) seeds world b's generator with ``s + b``, as
    ``CoverageVectorEnv.reset(seed=s)`` does; it takes effect at the next reset, and later
    resets (all or partial) draw on from the same generators, like the ParallelEnv's unseeded
    resets. It returns TorchRL's next seed for another env. Same seed and actions: the same bits.

    ## Arguments
    ``CoverageTorchEnv(scenario="paper", num_envs=1, seed=None, *, reward="team",
    reward_scale=1e4, n_neighbors=4, risk_patch=0, device="cpu", **overrides)``; ``scenario``
    is a preset name, a :class:`~tocc_env.scenario.Scenario` or a
    :class:`~tocc_env.scenarios.RandomizedFamily` (resampled per world at every reset);
    ``overrides`` are scenario fields (``frame_skip=10``, ``accident_rate=0.1`` …). The
    simulation runs in numpy on the CPU; ``device`` is where the tensors are put.

    ## Version History
    - v0: initial release.
    """

    def __init__(self, scenario: str | Scenario | RandomizedFamily = "paper", num_envs: int = 1,
                 seed: int | None = None, *, reward: str = "team", reward_scale: float = 1e4,
                 n_neighbors: int = 4, risk_patch: int = 0,
                 device: str | torch.device = "cpu", **overrides: Any):
        count = positive_int(num_envs, "num_envs")
        self.sim: Worlds = coverage_worlds(resolve_scenario(scenario, overrides), count,
                                           reward=reward, reward_scale=reward_scale,
                                           n_neighbors=n_neighbors, risk_patch=risk_patch)
        super().__init__(device=device, batch_size=torch.Size([count]))
        self.num_envs = count
        self.layout = self.sim.layout
        self.n_agents = self.sim.n
        self.agent_names = agent_names(self.n_agents)
        self.group_map = {GROUP: list(self.agent_names)}
        self.max_steps = self.sim.scenario.max_steps
        self._bound = 1.0 if self.sim.scenario.saturate else np.inf
        self._make_specs(self.sim.world(0).state_size())
        self._rngs = [seeding.np_random(None)[0] for _ in range(count)]
        if seed is not None:
            self.set_seed(seed)

    def _make_specs(self, state_size: int) -> None:
        n, d, dev = self.n_agents, self.layout.size, self.device
        infos = {key: Unbounded(shape=(n, 2) if key == "centroid" else (n,), device=dev)
                 for key in INFO_KEYS}
        action = (Bounded(-self._bound, self._bound, shape=(n, 2), device=dev)
                  if np.isfinite(self._bound) else Unbounded(shape=(n, 2), device=dev))
        flags = {key: Categorical(2, shape=(n, 1), dtype=torch.bool, device=dev)
                 for key in ("done", "terminated", "truncated")}
        self.full_observation_spec_unbatched = Composite(
            {GROUP: Composite({"observation": Unbounded(shape=(n, d), device=dev),
                               "info": Composite(infos, shape=(n,))}, shape=(n,)),
             "state": Unbounded(shape=(state_size,), device=dev)})
        self.full_action_spec_unbatched = Composite(
            {GROUP: Composite({"action": action}, shape=(n,))})
        self.full_reward_spec_unbatched = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=(n, 1), device=dev)}, shape=(n,))})
        self.full_done_spec_unbatched = Composite(
            {GROUP: Composite(flags, shape=(n,)),
             **{key: Categorical(2, shape=(1,), dtype=torch.bool, device=dev)
                for key in ("done", "terminated", "truncated")}})

    # ---- EnvBase hooks -------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
            return
        s = positive_int(seed, "seed", minimum=0)
        self._rngs = [seeding.np_random(s + b)[0] for b in range(self.num_envs)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        if kwargs:
            raise TypeError(f"CoverageTorchEnv.reset() got unknown arguments {sorted(kwargs)}; "
                            f"it takes a tensordict, optionally with a '_reset' mask")
        mask = self._reset_mask(tensordict)
        if mask is None or mask.any():
            self.sim.reset(self._rngs, mask)
        return self._output(None, np.zeros(self.num_envs, dtype=bool))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        _, rewards, truncated = self.sim.step(self._actions(tensordict.get((GROUP, "action"))))
        return self._output(rewards, truncated)

    # ---- helpers -------------------------------------------------------------------------------
    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """Worlds to reset: the root ``"_reset"`` (B, 1), else the group's (B, N, 1), where
        every robot of a world ends together; ``None``: all of them."""
        if tensordict is None:
            return None
        flag = tensordict.get("_reset", None)
        if flag is None:
            flag = tensordict.get((GROUP, "_reset"), None)
        if flag is None:
            return None
        return flag.reshape(self.num_envs, -1).any(-1).cpu().numpy()

    def _actions(self, action: torch.Tensor) -> np.ndarray:
        a = as_action(action.detach().cpu().numpy(), f"the {self.num_envs} envs",
                      (self.num_envs, self.n_agents, 2))
        return check_actions(a, self.agent_names, self._bound)

    def _output(self, rewards: np.ndarray | None, truncated: np.ndarray) -> TensorDictBase:
        sim, b, n = self.sim, self.num_envs, self.n_agents
        f32 = np.float32
        infos = {"mass": sim.mass.astype(f32), "centroid": sim.centroid.astype(f32),
                 "cost": sim.cost.astype(f32),
                 "time_cost": np.repeat(sim.time_cost.astype(f32)[:, None], n, axis=1),
                 "rms_response_time": np.repeat(sim.rms_response_time.astype(f32)[:, None], n,
                                                axis=1),
                 "dispatched": sim.dispatched.astype(f32),
                 "accident_id": sim.accident_ids.astype(f32),
                 "accidents_reached": np.repeat(sim.accidents_reached.astype(f32)[:, None], n,
                                                axis=1)}
        # Materialised, not broadcast views: TorchRL writes into these tensors in place when it
        # merges a partial reset.
        ended = torch.from_numpy(truncated.reshape(b, 1).copy())
        ended_each = ended[:, None, :].repeat(1, n, 1)
        never = torch.zeros_like(ended)
        group = {"observation": torch.from_numpy(sim.obs.copy()),
                 "info": TensorDict({k: torch.from_numpy(v) for k, v in infos.items()},
                                    batch_size=(b, n), device=self.device),
                 "done": ended_each, "truncated": ended_each.clone(),
                 "terminated": torch.zeros_like(ended_each)}
        if rewards is not None:
            group["reward"] = torch.from_numpy(rewards.astype(f32)[..., None])
        return TensorDict({GROUP: TensorDict(group, batch_size=(b, n), device=self.device),
                           "state": torch.from_numpy(sim.state()),
                           "done": ended, "truncated": ended.clone(), "terminated": never},
                          batch_size=self.batch_size, device=self.device)

    @property
    def scenarios(self) -> list[Scenario]:
        """The scenario of each world's current episode (a family draws one per reset)."""
        return list(self.sim.scenarios)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(scenario={self.sim.scenario.name!r}, "
                f"num_envs={self.num_envs}, n_agents={self.n_agents}, device={self.device})")
