"""A BenchMARL experiment on a tocc task: MAPPO, IPPO or MASAC with an MLP or GNN actor.

:func:`build_experiment` starts from BenchMARL's own YAML defaults and changes only what a run on
this env needs (the batch sizes, γ = 0.95, the learning rate, CSV logs, a checkpoint at the
end). The result is a plain BenchMARL ``Experiment``: ``.run()`` trains it, and its folder holds
``config.pkl`` and ``checkpoints/checkpoint_<frames>.pt``, which
:func:`agents.benchmarl.policy.load_benchmarl` reads back. Needs the ``benchmarl`` extra.
"""

from __future__ import annotations

from pathlib import Path

from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import GnnConfig, MlpConfig

from agents.benchmarl.task import TOCCTaskClass

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}
MODELS = {"mlp": MlpConfig, "gnn": GnnConfig}


def experiment_config(out: str | Path, *, iterations: int, frames_per_batch: int, n_envs: int,
                      minibatch: int, minibatch_iters: int, lr: float,
                      gamma: float) -> ExperimentConfig:
    """BenchMARL's default experiment config with the sizes of a run on this env.

    ``frames_per_batch`` env steps (of the whole team) are collected per iteration from ``n_envs``
    worlds; on-policy algorithms then make ``minibatch_iters`` passes (epochs) over them in
    minibatches of ``minibatch`` frames, off-policy ones ``minibatch_iters`` optimizer steps on
    batches of ``minibatch`` frames from the replay buffer. Evaluation is off
    (``tocc benchmark`` evaluates), logs are CSV files and one checkpoint is written at the end.
    """
    if iterations < 1:
        raise ValueError(f"iterations must be ≥ 1, got {iterations}")
    if frames_per_batch < n_envs or n_envs < 1:
        raise ValueError(f"need 1 ≤ n_envs ≤ frames_per_batch, got n_envs={n_envs}, "
                         f"frames_per_batch={frames_per_batch}")
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = iterations
    config.max_n_frames = None
    for prefix in ("on_policy", "off_policy"):
        setattr(config, f"{prefix}_collected_frames_per_batch", frames_per_batch)
        setattr(config, f"{prefix}_n_envs_per_worker", n_envs)
    config.on_policy_minibatch_size = minibatch
    config.on_policy_n_minibatch_iters = minibatch_iters
    config.off_policy_train_batch_size = minibatch
    config.off_policy_n_optimizer_steps = minibatch_iters
    config.off_policy_memory_size = max(100_000, frames_per_batch)
    config.lr = lr
    # γ = 0.95 did better than 0.99 with PPO on this env (DESIGN.md).
    config.gamma = gamma
    config.evaluation = False
    config.render = False
    config.loggers = ["csv"]
    config.create_json = False
    config.checkpoint_interval = 0
    config.checkpoint_at_end = True
    config.keep_checkpoints_num = 1
    folder = Path(out).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    config.save_folder = str(folder)
    return config


def build_experiment(task: TOCCTaskClass, out: str | Path, *, algorithm: str = "mappo",
                     model: str = "mlp", iterations: int = 2, frames_per_batch: int = 6000,
                     n_envs: int = 10, minibatch: int = 600, minibatch_iters: int = 10,
                     lr: float = 3e-4, gamma: float = 0.95, hidden: tuple[int, ...] = (256, 256),
                     seed: int = 0) -> Experiment:
    """A BenchMARL ``Experiment`` of ``algorithm`` (``mappo``, ``ippo``, ``masac``) with a
    ``model`` (``mlp``, ``gnn``) actor on ``task``, saving under ``out``.

    Critics are MLPs of ``hidden`` cells (a GNN cannot read the centralized critics' global state);
    an MLP actor has the same cells, a GNN actor is BenchMARL's default (``GraphConv`` over the
    fully connected team). Parameters are shared by all robots (BenchMARL's default). Ten
    epochs per batch as the SB3 PPO of ``tocc train``, not BenchMARL's 45: with 45, the updates
    took 91 of the 104 s of a MAPPO iteration of 3000 frames on 2 cores.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; allowed: {sorted(ALGORITHMS)}")
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; allowed: {sorted(MODELS)}")
    critic = MlpConfig.get_from_yaml()
    critic.num_cells = list(hidden)
    actor = MODELS[model].get_from_yaml()
    if model == "mlp":
        actor.num_cells = list(hidden)
    config = experiment_config(out, iterations=iterations, frames_per_batch=frames_per_batch,
                               n_envs=n_envs, minibatch=minibatch, minibatch_iters=minibatch_iters,
                               lr=lr, gamma=gamma)
    return Experiment(task=task, algorithm_config=ALGORITHMS[algorithm].get_from_yaml(),
                      model_config=actor, critic_model_config=critic, seed=seed, config=config)


def latest_checkpoint(experiment: Experiment) -> Path:
    """The checkpoint file the experiment wrote last."""
    files = sorted((Path(experiment.folder_name) / "checkpoints").glob("checkpoint_*.pt"),
                   key=lambda f: int(f.stem.split("_")[-1]))
    if not files:
        raise FileNotFoundError(f"experiment {experiment.folder_name} has written no checkpoint")
    return files[-1]
