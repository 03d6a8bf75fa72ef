"""Shipped models, load_policy and its errors, and the ``tocc train`` command end to end."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import load_policy
from agents.cli import main
from agents.policies import MODELS_DIR, ModelLoadError, list_models
from tocc_env import TOCCParallelEnv
from tocc_env.policy import Policy
from tocc_env.rollout import run_episode
from tocc_env.scenarios import paper

TINY = ["--n-robots", "2", "--envs", "1", "--n-steps", "32", "--batch-size", "64", "--epochs",
        "1", "--net", "8", "--eval-every", "0", "--no-progress"]


def test_shipped_model_runs_an_episode():
    assert "ppo_shared" in list_models()
    policy = load_policy("ppo_shared", "paper")
    assert isinstance(policy, Policy)
    assert policy.control_period == pytest.approx(0.1)
    sc = paper(horizon=2.0)
    episode = run_episode(TOCCParallelEnv(sc), load_policy("ppo_shared", sc), seed=1000)
    assert episode.steps == sc.max_steps and np.isfinite(episode.mean_time_cost)
    assert np.abs(episode.velocity).max() > 0


def test_unknown_name_lists_available_models():
    with pytest.raises(FileNotFoundError, match="available: .*ppo_shared"):
        load_policy("no_such_model", "paper")


def test_path_needs_trust(tmp_path):
    with pytest.raises(PermissionError, match="trust_path=True"):
        load_policy(MODELS_DIR / "ppo_shared.zip", "paper")
    copy = tmp_path / "mine.zip"
    shutil.copy(MODELS_DIR / "ppo_shared.zip", copy)
    shutil.copy(MODELS_DIR / "ppo_shared.json", tmp_path / "mine.json")
    assert load_policy(str(copy), "paper", trust_path=True).control_period == pytest.approx(0.1)


def test_corrupt_or_incomplete_model_gives_clear_errors(tmp_path):
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ModelLoadError, match="card .* is missing"):
        load_policy(bad, "paper", trust_path=True)
    shutil.copy(MODELS_DIR / "ppo_shared.json", tmp_path / "bad.json")
    with pytest.raises(ModelLoadError, match="could not load model"):
        load_policy(bad, "paper", trust_path=True)
    (tmp_path / "bad.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ModelLoadError, match="not a .* model card"):
        load_policy(bad, "paper", trust_path=True)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(tmp_path / "absent.zip", "paper", trust_path=True)


def test_train_checkpoint_resume_and_load(tmp_path):
    out = tmp_path / "run"
    args = ["train", "--scenario", "paper", "--steps", "128", "--seed", "3", "--out", str(out),
            "--checkpoint-every", "64", *TINY]
    assert main(args) == 0
    card = json.loads((out / "checkpoint.json").read_text())
    assert card["num_timesteps"] == 128 and card["normalization"]["mean"]
    assert not list(out.glob(".*tmp*")), "temporary checkpoint files left behind"
    assert main([*args[:4], "256", *args[5:], "--resume"]) == 0
    assert json.loads((out / "model.json").read_text())["num_timesteps"] == 256
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    policy = load_policy(out / "model.zip", "paper", trust_path=True)
    assert policy.control_period == pytest.approx(0.1)


def test_train_sac_and_greedy_pretraining(tmp_path):
    assert main(["train", "--algo", "sac", "--steps", "64", "--out", str(tmp_path / "sac"),
                 *TINY]) == 0
    assert main(["train", "--steps", "64", "--pretrain-greedy", "128", "--out",
                 str(tmp_path / "bc"), *TINY]) == 0
