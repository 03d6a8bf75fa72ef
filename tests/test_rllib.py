"""RLlib (the optional ``distributed`` extra): a clear error without Ray, a smoke test of a couple
of PPO iterations on a local Ray cluster, and its checkpoint behind the policy protocol."""

from __future__ import annotations

import math
import pickle
import shutil
import sys

import numpy as np
import pytest

from agents import rllib_train
from agents.checkpoints import ModelLoadError, fingerprint, load_checkpoint
from tocc_env.scenarios import paper, randomized

TINY = {"num_env_runners": 1, "train_batch": 60, "minibatch": 30, "epochs": 1,
        "hidden": (16,), "verbose": False}
# 3-robot worlds resampled at every reset; 20 env steps of 0.1 s per episode.
ENV_CONFIG = {"scenario": "randomized", "n_robots": 3, "frame_skip": 10, "horizon": 2.0}


def test_without_ray_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)   # makes `import ray` raise ImportError
    with pytest.raises(ImportError, match="'distributed' extra"):
        rllib_train.require_ray()
    with pytest.raises(ImportError, match="'distributed' extra"):
        rllib_train.train(1, {"scenario": "paper"})


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def trained(cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib") / "ckpt"
    return rllib_train.train(2, ENV_CONFIG, out=out, **TINY), out


@pytest.mark.slow
def test_rllib_ppo_smoke_on_a_local_cluster(trained):
    history, out = trained
    assert [h["iteration"] for h in history] == [1, 2]
    assert history[1]["env_steps"] > history[0]["env_steps"] >= 60
    assert math.isfinite(history[1]["episode_return_mean"])
    assert (out / "rllib_checkpoint.json").is_file()
    resumed = rllib_train.train(1, ENV_CONFIG, restore=out, **TINY)
    assert resumed[0]["env_steps"] > history[1]["env_steps"]   # counters carried over


@pytest.mark.slow
def test_checkpoint_loads_as_a_policy_that_acts_with_the_module_mean(trained):
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    import tocc_env
    from tocc_env.policy import Policy
    from tocc_env.rollout import run_episode

    _, out = trained
    before = fingerprint(out)
    # One module for every robot: it acts for a team of any size, here the paper's 4.
    sc = paper(horizon=1.0, resolution=40)
    policy = load_checkpoint(out, sc, trust=True)
    assert isinstance(policy, Policy) and policy.control_period == pytest.approx(0.1)
    assert fingerprint(out) == before

    env = tocc_env.parallel_env(sc)
    obs, _ = env.reset(seed=5)
    policy.reset()
    actions = policy(obs)
    module = RLModule.from_checkpoint(str(out / "learner_group/learner/rl_module/shared"))
    block = torch.as_tensor(np.stack([obs[a] for a in env.agents]))
    mean = module.forward_inference({"obs": block})["action_dist_inputs"][:, :2].detach().numpy()
    np.testing.assert_allclose(np.stack([actions[a] for a in env.agents]),
                               np.clip(mean, -1, 1), atol=1e-6)

    first = run_episode(tocc_env.parallel_env(sc), policy, seed=100)
    again = run_episode(tocc_env.parallel_env(sc), policy, seed=100)
    assert first.steps == sc.max_steps and np.isfinite(first.mean_time_cost)
    np.testing.assert_array_equal(first.positions, again.positions)
    assert np.abs(first.velocity).max() > 0
    assert np.isfinite(run_episode(tocc_env.parallel_env(randomized(7, horizon=0.5)),
                                   load_checkpoint(out, randomized(7, horizon=0.5), trust=True),
                                   seed=0).mean_time_cost)


@pytest.mark.slow
def test_checkpoint_needs_trust_and_a_fitting_env_config(trained, tmp_path):
    from ray import cloudpickle  # the config holds a lambda (the policy mapping)

    _, out = trained
    with pytest.raises(PermissionError, match="trust=True"):
        load_checkpoint(out, paper())
    with pytest.raises(ModelLoadError, match="not a whole number of the scenario's env steps"):
        load_checkpoint(out, paper(frame_skip=3), trust=True)     # steps of 0.03 s, acts every 0.1 s
    # The same module said to be trained with a risk patch: its observations would not fit.
    patched = tmp_path / "patched"
    shutil.copytree(out, patched)
    ctor_file = patched / "class_and_ctor_args.pkl"
    ctor = pickle.loads(ctor_file.read_bytes())
    ctor["ctor_args_and_kwargs"][0][0]["env_config"]["risk_patch"] = 3
    ctor_file.write_bytes(cloudpickle.dumps(ctor))
    with pytest.raises(ModelLoadError, match="expects observations of shape"):
        load_checkpoint(patched, paper(), trust=True)
    with pytest.raises(ValueError, match="not a checkpoint of a known format"):
        load_checkpoint(tmp_path, paper(), trust=True)
