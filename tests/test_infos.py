"""Infos are numbers and fixed-shape arrays only, the same keys, shapes and dtypes from reset to the
horizon, in every form of the env: clients that turn infos into arrays (TorchRL's
PettingZooWrapper builds its info spec with ``torch.as_tensor``) must be able to read them."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import tocc_env
from tocc_env.scenarios import RandomizedFamily

FAST = {"dt": 0.05, "resolution": 32, "horizon": 6.0}
OPTIONS = [
    pytest.param("paper", {}, id="paper"),
    # Often-dispatched robots: records appear, get answered and are reached within the episode.
    pytest.param("paper", {"accident_rate": 2.0, "dwell_time": 0.2}, id="accidents"),
    pytest.param("paper", {"reward": "marginal", "accident_rate": 1.0}, id="marginal-accidents"),
    pytest.param("paper", {"risk_patch": 3}, id="risk-patch"),
    pytest.param(RandomizedFamily(3), {}, id="randomized"),
]


def _signature(value) -> tuple:
    """(kind, shape, dtype) of an info value; fails on anything but a number or a numeric array."""
    if isinstance(value, (bool, np.bool_)):
        return ("bool", (), "bool")
    if isinstance(value, (int, np.integer)):
        return ("int", (), "int")
    if isinstance(value, (float, np.floating)):
        assert np.isfinite(value), value
        return ("float", (), "float")
    assert isinstance(value, np.ndarray), f"{type(value).__name__} {value!r} is not numeric"
    assert value.dtype.kind in "biuf", f"array of dtype {value.dtype}"
    if value.dtype.kind == "f":
        assert np.isfinite(value).all()
    return ("array", value.shape, value.dtype.str)


def _signatures(info: dict) -> dict:
    return {k: _signature(v) for k, v in info.items()}


@pytest.mark.parametrize(("scenario", "options"), OPTIONS)
def test_parallel_infos_keep_keys_shapes_and_dtypes(scenario, options):
    env = tocc_env.parallel_env(scenario, **FAST, **options)
    _, infos = env.reset(seed=0)
    first = {a: _signatures(i) for a, i in infos.items()}
    rng = np.random.default_rng(0)
    answered = reached = 0
    while env.agents:
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        *_, infos = env.step(actions)
        assert {a: _signatures(i) for a, i in infos.items()} == first
        ids = [infos[a]["accident_id"] for a in env.possible_agents]
        answered += sum(k >= 0 for k in ids)
        reached += infos["robot_0"]["accidents_reached"]
        for i, k in enumerate(ids):
            assert (k >= 0) == infos[f"robot_{i}"]["dispatched"]
            if k >= 0:
                assert env.accident_log[k].robot == i
    if options.get("accident_rate"):
        assert answered > 0 and reached == sum(a.resolved for a in env.accident_log)


def test_infos_become_tensors():
    torch = pytest.importorskip("torch")
    env = tocc_env.parallel_env("paper", **FAST, accident_rate=2.0)
    _, infos = env.reset(seed=1)
    numeric = {torch.bool, torch.int64, torch.float32, torch.float64}
    for info in infos.values():
        for key, value in info.items():
            tensor = torch.as_tensor(value)   # what PettingZooWrapper does to every info value
            assert tensor.dtype in numeric and tuple(tensor.shape) == np.shape(value), key


def test_aec_infos_keep_keys():
    env = tocc_env.env("paper", **FAST, accident_rate=2.0)
    env.reset(seed=0)
    first = _signatures(env.infos["robot_0"])
    for agent in env.agent_iter():
        *_, term, trunc, info = env.last()
        assert _signatures(info) == first
        env.step(None if term or trunc else np.zeros(2, np.float32))


def test_gymnasium_infos_keep_keys():
    env = gymnasium.make("tocc_env/Coverage-v0", scenario="paper", accident_rate=2.0, **FAST)
    _, info = env.reset(seed=0)
    first = _signatures(info)
    assert first["accident_id"] == ("array", (4,), np.dtype(np.int64).str)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros((4, 2), np.float32))
        assert _signatures(info) == first
        done = term or trunc

@pytest.mark.parametrize("rate", [0.0, 2.0], ids=["batched", "per-world-accidents"])
def test_vector_infos_keep_keys(rate):
    venv = gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=3, scenario="paper",
                              accident_rate=rate, **FAST)
    _, info = venv.reset(seed=0)
    first = _signatures(info)
    assert first["accident_id"] == ("array", (3, 4), np.dtype(np.int64).str)
    assert first["accidents_reached"] == ("array", (3,), np.dtype(np.int64).str)
    for _ in range(40):
        *_, info = venv.step(np.zeros((3, 4, 2), np.float32))
        assert _signatures(info) == first
