"""BenchMARL (the optional ``benchmarl`` extra): the tocc tasks, MAPPO / IPPO / MASAC with MLP and
GNN actors through BenchMARL's ``Experiment``, and a checkpoint behind the policy protocol."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl")

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

import tocc_env
from agents.benchmarl.policy import BenchMARLPolicy
from agents.benchmarl.task import TOCCTask, task_scenario
from agents.benchmarl.training import build_experiment, latest_checkpoint
from agents.checkpoints import ModelLoadError, fingerprint, load_checkpoint
from tocc_env.rollout import run_episode
from tocc_env.scenarios import paper

# 20 env steps of 0.1 s on a coarse grid: an iteration is two worlds' worth of one episode.
SMALL = {"horizon": 2.0, "resolution": 40}
TINY = {"iterations": 2, "frames_per_batch": 40, "n_envs": 2, "minibatch": 20,
        "minibatch_iters": 2, "hidden": (16,)}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Two MAPPO iterations (BenchMARL's Experiment, the native batched env) and its checkpoint."""
    experiment = build_experiment(TOCCTask.PAPER.get_task(SMALL),
                                  tmp_path_factory.mktemp("benchmarl"), **TINY)
    experiment.run()
    return experiment, latest_checkpoint(experiment)


def test_two_mappo_iterations_run_and_save_a_checkpoint(trained):
    experiment, checkpoint = trained
    assert experiment.n_iters_performed == 2
    assert experiment.total_frames == 2 * TINY["frames_per_batch"]
    assert checkpoint.name == f"checkpoint_{experiment.total_frames}.pt"
    assert np.isfinite(experiment.mean_return)


def test_the_example_trains_two_mappo_iterations_and_says_how_to_benchmark(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location(
        "benchmarl_mappo", Path(__file__).resolve().parents[1] / "examples" / "benchmarl_mappo.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    threads = torch.get_num_threads()
    try:
        assert example.main(["--iterations", "2", "--frames-per-batch", "40", "--envs", "2",
                             "--out", str(tmp_path)]) == 0
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    (folder,) = tmp_path.iterdir()
    assert f"checkpoint: {folder / 'checkpoints' / 'checkpoint_80.pt'}" in out
    assert f"tocc benchmark --policies greedy fixed_time lloyd {folder} --trust-checkpoints" in out


@pytest.mark.parametrize("task", list(TOCCTask))
@pytest.mark.parametrize("backend", ["native", "pettingzoo"])
def test_tasks_build_envs_that_pass_torchrl_checks(task, backend):
    config = {**SMALL, "backend": backend, **({"n_robots": 3} if task is TOCCTask.RANDOMIZED else {})}
    built = task.get_task(config)
    env = built.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    check_env_specs(env)
    n = 3 if task is TOCCTask.RANDOMIZED else 4
    assert built.group_map(env) == {"agents": [f"robot_{i}" for i in range(n)]}
    obs = built.observation_spec(env)
    assert list(obs.keys(True, True)) == [("agents", "observation")]
    assert obs["agents", "observation"].shape == (n, env.layout.size if backend == "native"
                                                  else tocc_env.parallel_env("paper").layout.size)
    assert built.state_spec(env)["state"].shape == (7 * n + 1,)
    assert built.action_spec(env)["agents", "action"].shape == (n, 2)
    assert built.max_steps(env) == 20


def test_yaml_defaults_are_the_dataclass_defaults_and_bad_fields_are_refused():
    paper_task = TOCCTask.PAPER.get_from_yaml()
    assert paper_task.config == TOCCTask.PAPER.get_task({}).config
    assert TOCCTask.RANDOMIZED.get_from_yaml().config["n_robots"] == 4
    assert task_scenario("paper", paper_task.config).step_period == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"'rewrd' \(did you mean 'reward'\?\)"):
        TOCCTask.PAPER.get_task({"rewrd": "team"})
    with pytest.raises(ValueError, match="n_robots"):
        TOCCTask.PAPER.get_task({"n_robots": 3})      # the paper's team is fixed
    with pytest.raises(ValueError, match=r"backend must be one of \['pettingzoo', 'native'\]"):
        TOCCTask.PAPER.get_task({"backend": "vmas"})
    with pytest.raises(ValueError, match="continuous actions only"):
        paper_task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")


@pytest.mark.parametrize("algorithm, model", [("ippo", "gnn"), ("masac", "mlp")])
def test_other_algorithms_and_the_gnn_run_an_iteration(tmp_path, algorithm, model):
    task = TOCCTask.RANDOMIZED.get_task({**SMALL, "n_robots": 3})
    experiment = build_experiment(task, tmp_path, algorithm=algorithm, model=model,
                                  **{**TINY, "iterations": 1})
    experiment.run()
    assert experiment.n_iters_performed == 1
    assert latest_checkpoint(experiment).is_file()


def test_checkpoint_loads_as_a_policy_that_acts_as_trained(trained):
    experiment, checkpoint = trained
    sc = paper(**SMALL)
    before = fingerprint(checkpoint.parent.parent)
    policy = load_checkpoint(checkpoint.parent.parent, sc, trust=True)   # the folder: latest .pt
    assert isinstance(policy, BenchMARLPolicy) and isinstance(policy, tocc_env.policy.Policy)
    assert policy.control_period == pytest.approx(0.1)
    assert fingerprint(checkpoint.parent.parent) == before      # loading wrote nothing there

    env = tocc_env.parallel_env(sc)
    obs, _ = env.reset(seed=3)
    policy.reset()
    actions = policy(obs)
    block = torch.as_tensor(np.stack([obs[a] for a in env.agents]))[None]
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        trained_actions = experiment.policy(TensorDict({("agents", "observation"): block},
                                                       batch_size=[1]))["agents", "action"][0]
    np.testing.assert_allclose(np.stack([actions[a] for a in env.agents]), trained_actions.numpy(),
                               atol=1e-6)

    episode = run_episode(tocc_env.parallel_env(sc), policy, seed=100)
    again = run_episode(tocc_env.parallel_env(sc), load_checkpoint(checkpoint, sc, trust=True),
                        seed=100)
    assert episode.steps == sc.max_steps and np.isfinite(episode.mean_time_cost)
    assert np.abs(episode.velocity).max() > 0
    np.testing.assert_array_equal(episode.positions, again.positions)


def test_checkpoint_needs_trust_and_a_fitting_team(trained):
    _, checkpoint = trained
    with pytest.raises(PermissionError, match="trust=True"):
        load_checkpoint(checkpoint, paper())
    with pytest.raises(ModelLoadError, match="teams of 4 robots"):
        load_checkpoint(checkpoint, paper(speeds=(8.0, 10.0, 12.0)), trust=True)


@pytest.mark.slow
def test_benchmark_runs_benchmarl_and_rllib_checkpoints_beside_greedy(trained, tmp_path, capsys):
    ray = pytest.importorskip("ray")
    from agents import rllib_train
    from agents.cli import main

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rllib_train.train(1, {"scenario": "paper", "frame_skip": 10, **SMALL},
                          out=tmp_path / "rllib", num_env_runners=0, train_batch=40,
                          minibatch=20, epochs=1, hidden=(16,), verbose=False)
    finally:
        ray.shutdown()
    benchmarl_folder = trained[1].parent.parent
    args = ["benchmark", "--policies", "greedy", str(benchmarl_folder), str(tmp_path / "rllib"),
            "--scenarios", "paper", "--episodes", "1", "--horizon", "1", "--accident-rate", "0",
            "--workers", "1", "--no-plot", "--no-report", "--out", str(tmp_path / "bench")]
    assert main(args) == 2                                   # refused without the opt-in
    assert "--trust-checkpoints" in capsys.readouterr().err
    assert main([*args, "--trust-checkpoints"]) == 0
    rows = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert {r["policy"] for r in rows} == {"greedy", str(benchmarl_folder), str(tmp_path / "rllib")}
    assert all(np.isfinite(r["mean_time_cost"]) for r in rows)
