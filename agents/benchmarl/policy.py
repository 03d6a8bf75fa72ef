"""A BenchMARL checkpoint of a tocc task as a policy of :mod:`tocc_env.policy`.

A BenchMARL experiment folder holds ``config.pkl`` (the task, algorithm, models and experiment
config, pickled) and ``checkpoints/checkpoint_<frames>.pt`` (the state of the losses, buffers and
collector). :func:`load_benchmarl` takes the folder (its latest checkpoint) or one ``.pt`` file in
it, rebuilds the experiment from ``config.pkl`` in a scratch folder (so the checkpoint's folder is
never written to), loads the trained weights and keeps the policy. **Both files are pickles:
loading runs code from them**, so :func:`agents.checkpoints.load_checkpoint` asks for
``trust=True`` first. Needs the ``benchmarl`` extra.
"""

from __future__ import annotations

import copy
import pickle
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from agents.checkpoints import ModelLoadError
from agents.trained_policy import TrainedPolicy, check_control_period
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario

CONFIG_FILE = "config.pkl"
# The order in which BenchMARL's Experiment pickles its parts into config.pkl.
_CONFIG_PARTS = ("task", "task_config", "algorithm_config", "model_config", "seed",
                 "experiment_config", "critic_model_config", "callbacks")


def is_benchmarl_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is a BenchMARL experiment folder or a ``.pt`` checkpoint inside one."""
    p = Path(path)
    if p.is_dir():
        return (p / CONFIG_FILE).is_file()
    return p.suffix == ".pt" and (p.parent.parent / CONFIG_FILE).is_file()


def checkpoint_file(path: str | Path) -> Path:
    """The ``.pt`` file ``path`` names: itself, or an experiment folder's latest checkpoint."""
    p = Path(path)
    if not p.is_dir():
        return p
    files = sorted((p / "checkpoints").glob("checkpoint_*.pt"), key=_frames)
    if not files:
        raise ModelLoadError(f"BenchMARL experiment {p} has no checkpoints/checkpoint_*.pt (it "
                             f"saves one at the end with checkpoint_at_end, or every "
                             f"checkpoint_interval frames)")
    return files[-1]


def _frames(file: Path) -> int:
    tail = file.stem.rsplit("_", 1)[-1]
    return int(tail) if tail.isdigit() else -1


class BenchMARLPolicy(TrainedPolicy):
    """A policy trained by BenchMARL on a tocc task, acting for every robot.

    ## Protocol
    :class:`tocc_env.policy.Policy`: ``name``, ``control_period``, ``reset()``,
    ``__call__(observations) -> actions``. Actions are deterministic (BenchMARL's
    ``ExplorationType.DETERMINISTIC``: the mode of the action distribution, in [−1, 1]²).

    ## Team and observations
    The actor acts on the team's observation block, so the team must have the size it was trained
    with; ``layout`` is the training task's :class:`~tocc_env.observation.ObservationLayout`. The
    ``centroid_velocity`` entry is measured over the policy's own period
    (:mod:`agents.trained_policy`).

    ## Control period
    ``frame_skip × scenario.dt`` with the training task's ``frame_skip``.
    """

    def __init__(self, actor: Any, scenario: Scenario, *, group: str, frame_skip: int,
                 layout: ObservationLayout, name: str):
        super().__init__(scenario, control_period=frame_skip * scenario.dt, layout=layout,
                         name=name)
        self._actor = actor
        self._group = group

    def _act(self, obs: np.ndarray) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        td = TensorDict({(self._group, "observation"): torch.as_tensor(obs[None], dtype=torch.float32)},
                        batch_size=[1])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return self._actor(td)[(self._group, "action")][0].numpy()


def load_benchmarl(path: str | Path, scenario: Scenario) -> BenchMARLPolicy:
    """The BenchMARL checkpoint at ``path`` (an experiment folder or a ``.pt`` file in its
    ``checkpoints/``) as a policy for ``scenario``.

    Raises :class:`~agents.checkpoints.ModelLoadError` for a checkpoint that is unreadable, not
    of a tocc task, or trained for another team size or an env step the scenario cannot run.
    """
    try:
        import torch

        from agents.benchmarl.task import TOCCTaskClass, task_config, task_scenario
    except ImportError as exc:
        raise ImportError(f"{path} is a BenchMARL checkpoint: loading it needs the 'benchmarl' "
                          f"extra (pip install -e '.[benchmarl]' with torch==2.13.0 in the same "
                          f"command); import failed: {exc}") from exc

    ckpt = checkpoint_file(path)
    parts = _read_config(ckpt.parent.parent / CONFIG_FILE)
    task = parts["task"]
    if not isinstance(task, TOCCTaskClass):
        raise ModelLoadError(f"{ckpt} was trained on {task!r}, not on a tocc task")
    task.config = task_config(task.name.lower(), parts["task_config"])
    trained = task_scenario(task.name.lower(), task.config)
    if trained.n_robots != scenario.n_robots:
        raise ModelLoadError(f"{ckpt} was trained for teams of {trained.n_robots} robots; the "
                             f"scenario {scenario.name!r} has {scenario.n_robots}")
    frame_skip = int(task.config["frame_skip"])
    check_control_period(frame_skip * scenario.dt, scenario, ckpt)
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        with tempfile.TemporaryDirectory() as scratch:
            experiment = _experiment(parts, task, scratch)
            for group in experiment.group_map:
                experiment.losses[group].load_state_dict(state[f"loss_{group}"])
            actor = experiment.policy
            experiment.close()
    except ModelLoadError:
        raise
    except Exception as exc:  # noqa: BLE001 (torch, pickle and BenchMARL raise anything)
        raise ModelLoadError(f"could not load BenchMARL checkpoint {ckpt}: "
                             f"{type(exc).__name__}: {exc}") from None
    layout = ObservationLayout(n_neighbors=int(task.config["n_neighbors"]),
                               patch=int(task.config["risk_patch"]))
    (group,) = experiment.group_map
    return BenchMARLPolicy(actor, scenario, group=group, frame_skip=frame_skip, layout=layout,
                           name=f"benchmarl:{ckpt.parent.parent.resolve().name}")


def _read_config(file: Path) -> dict[str, Any]:
    try:
        with open(file, "rb") as f:
            return {part: pickle.load(f) for part in _CONFIG_PARTS}
    except Exception as exc:  # noqa: BLE001 (a broken pickle raises anything)
        raise ModelLoadError(f"could not read BenchMARL config {file}: "
                             f"{type(exc).__name__}: {exc}") from None


def _experiment(parts: dict[str, Any], task: Any, scratch: str) -> Any:
    """The checkpoint's experiment, rebuilt on the CPU to act only: one world, no logs, no
    evaluation, its files in ``scratch``."""
    from benchmarl.experiment import Experiment

    config = copy.deepcopy(parts["experiment_config"])
    config.save_folder = scratch
    config.restore_file = None
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.loggers = []
    config.create_json = False
    config.evaluation = False
    config.render = False
    config.checkpoint_interval = 0
    config.checkpoint_at_end = False
    config.evaluation_episodes = 1
    config.max_n_iters, config.max_n_frames = 1, None
    for prefix in ("on_policy", "off_policy"):
        setattr(config, f"{prefix}_n_envs_per_worker", 1)
        setattr(config, f"{prefix}_collected_frames_per_batch", 1)
    config.on_policy_minibatch_size = config.off_policy_train_batch_size = 1
    return Experiment(task=task, algorithm_config=parts["algorithm_config"],
                      model_config=parts["model_config"],
                      critic_model_config=parts["critic_model_config"], seed=parts["seed"],
                      config=config)
