"""RLlib training (the optional ``distributed`` extra): a clear error without Ray, and a smoke test
of a couple of PPO iterations on a local Ray cluster when Ray is installed."""

from __future__ import annotations

import math
import sys

import pytest

from agents import rllib_train


def test_without_ray_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)   # makes `import ray` raise ImportError
    with pytest.raises(ImportError, match="'distributed' extra"):
        rllib_train.require_ray()
    with pytest.raises(ImportError, match="'distributed' extra"):
        rllib_train.train(1, {"scenario": "paper"})


@pytest.mark.slow
def test_rllib_ppo_smoke_on_a_local_cluster(tmp_path):
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    tiny = {"num_env_runners": 1, "train_batch": 60, "minibatch": 30, "epochs": 1,
            "hidden": (16,), "verbose": False}
    # 3-robot worlds resampled at every reset; 20 env steps of 0.1 s per episode.
    env_config = {"scenario": "randomized", "n_robots": 3, "frame_skip": 10, "horizon": 2.0}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        history = rllib_train.train(2, env_config, out=tmp_path / "ckpt", **tiny)
        assert [h["iteration"] for h in history] == [1, 2]
        assert history[1]["env_steps"] > history[0]["env_steps"] >= 60
        assert math.isfinite(history[1]["episode_return_mean"])
        assert (tmp_path / "ckpt" / "rllib_checkpoint.json").is_file()
        resumed = rllib_train.train(1, env_config, restore=tmp_path / "ckpt", **tiny)
        assert resumed[0]["env_steps"] > history[1]["env_steps"]   # counters carried over
    finally:
        ray.shutdown()
