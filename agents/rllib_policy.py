"""An RLlib checkpoint (``tocc train-rllib``'s, or any PPO on ``tocc_env.parallel_env``) as a
policy of :mod:`tocc_env.policy`.

A checkpoint is the folder ``Algorithm.save_to_path`` writes (``rllib_checkpoint.json`` at its
top). Only its RL module and the env config are read: the module from
``learner_group/learner/rl_module/<module id>``, the env config from the algorithm config pickled
beside it. **Both are pickles: loading runs code from the checkpoint**, so
:func:`agents.checkpoints.load_checkpoint` asks for ``trust=True`` first. Needs the ``distributed``
extra (Ray).
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from agents.checkpoints import ModelLoadError
from agents.rllib_train import MODULE_ID, require_ray
from agents.trained_policy import TrainedPolicy, check_control_period
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario

MARKER = "rllib_checkpoint.json"
_MODULES = Path("learner_group") / "learner" / "rl_module"


def is_rllib_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is an RLlib algorithm checkpoint folder."""
    return (Path(path) / MARKER).is_file()


class RLlibPolicy(TrainedPolicy):
    """A PPO module trained with RLlib acting for every robot from its own observation.

    ## Protocol
    :class:`tocc_env.policy.Policy`: ``name``, ``control_period``, ``reset()``,
    ``__call__(observations) -> actions``. Actions are deterministic: the mean of the module's
    Gaussian, clipped to the action box [−1, 1]² as RLlib does when it acts.

    ## Control period
    ``frame_skip × scenario.dt`` with the ``frame_skip`` of the training env config: the module
    acts as often as it did in training; the runner holds its action in between. The
    ``centroid_velocity`` entry is measured over that period (:mod:`agents.trained_policy`).
    """

    def __init__(self, module: Any, scenario: Scenario, *, frame_skip: int,
                 layout: ObservationLayout, name: str):
        super().__init__(scenario, control_period=frame_skip * scenario.dt, layout=layout,
                         name=name)
        self._module = module

    def _act(self, obs: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            out = self._module.forward_inference({"obs": torch.as_tensor(obs, dtype=torch.float32)})
        return out["action_dist_inputs"][:, :2].numpy()


def load_rllib(path: str | Path, scenario: Scenario) -> RLlibPolicy:
    """The RLlib checkpoint folder ``path`` as a policy for ``scenario``.

    Raises :class:`ModelLoadError` for a folder that is not a PPO checkpoint on this env, or
    whose observations do not fit the scenario. Loading unpickles files of the checkpoint.
    """
    require_ray()
    from ray.rllib.core.rl_module.rl_module import RLModule

    folder = Path(path)
    if not is_rllib_checkpoint(folder):
        raise ModelLoadError(f"{folder} is not an RLlib checkpoint (no {MARKER})")
    env_config = _env_config(folder)
    module_dir = _module_dir(folder)
    try:
        module = RLModule.from_checkpoint(str(module_dir.resolve()))
    except Exception as exc:  # noqa: BLE001 (RLlib raises anything from pickle, torch, its own checks)
        raise ModelLoadError(f"could not load the RL module {module_dir}: "
                             f"{type(exc).__name__}: {exc}") from None
    layout = ObservationLayout(n_neighbors=int(env_config.get("n_neighbors", 4)),
                               patch=int(env_config.get("risk_patch", 0)))
    shape = tuple(module.observation_space.shape)
    if shape != (layout.size,):
        raise ModelLoadError(f"RL module {module_dir} expects observations of shape {shape}, "
                             f"its env config gives ({layout.size},)")
    if tuple(module.action_space.shape) != (2,):
        raise ModelLoadError(f"RL module {module_dir} acts in {module.action_space}, not a "
                             f"velocity in [-1, 1]²")
    frame_skip = int(env_config.get("frame_skip", 1))
    check_control_period(frame_skip * scenario.dt, scenario, folder)
    return RLlibPolicy(module, scenario, frame_skip=frame_skip, layout=layout,
                       name=f"rllib:{folder.resolve().name}")


def _env_config(folder: Path) -> dict[str, Any]:
    try:
        with open(folder / "class_and_ctor_args.pkl", "rb") as f:
            ctor = pickle.load(f)
        config = ctor["ctor_args_and_kwargs"][0][0]
    except Exception as exc:  # noqa: BLE001 (a broken pickle raises anything)
        raise ModelLoadError(f"could not read the algorithm config of {folder}: "
                             f"{type(exc).__name__}: {exc}") from None
    env_config = config.get("env_config") if isinstance(config, dict) else None
    if not isinstance(env_config, dict):
        raise ModelLoadError(f"{folder} holds no env config: not an RLlib PPO checkpoint")
    return env_config


def _module_dir(folder: Path) -> Path:
    modules = sorted(p for p in (folder / _MODULES).glob("*") if p.is_dir())
    if len(modules) == 1:
        return modules[0]
    for p in modules:
        if p.name == MODULE_ID:
            return p
    raise ModelLoadError(f"{folder / _MODULES} holds modules {[p.name for p in modules]}; a policy "
                         f"for every robot needs exactly one, or one named {MODULE_ID!r}")
