"""``tocc finetune``: files, resume to the bit, determinism, refusals, and the fitted model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agents.cli import main
from agents.finetune import centered_ranks, tuned_names
from agents.gnn import CoverageGNN, neighbour_graph
from agents.gnn_policy import load_gnn, save_gnn
from tocc_env.observation import ObservationLayout
from tocc_env.parallel_env import TOCCParallelEnv
from tocc_env.scenarios import randomized

# Tiny: 1 s episodes, 2 pairs on a pool of 3 worlds of 2–4 robots, one validation start and world.
TINY = ["--pairs", "2", "--pool", "3", "--sizes", "2", "4", "--paper-fraction", "0.5",
        "--horizon", "1", "--validation-starts", "1", "--validation-worlds", "1",
        "--validation-horizon", "1", "--sigma", "0.05", "--lr", "0.01", "--seed", "4",
        "--no-progress"]


@pytest.fixture(scope="module")
def init(tmp_path_factory):
    """A small random GNN with a DAgger-like card."""
    torch.manual_seed(0)
    net = CoverageGNN(ObservationLayout(n_neighbors=6, risk_map=4), hidden=16, rounds=2,
                      greedy_radius=0.01)
    return save_gnn(net, tmp_path_factory.mktemp("init") / "tiny", action_repeat=5,
                    extra={"training": {"recipe": "DAgger from the planner", "iterations": 1}})


def _finetune(init, out, *extra: str) -> None:
    assert main(["finetune", "--init", str(init), "--out", str(out), *TINY, *extra]) == 0


def _weights(path):
    return torch.load(path, weights_only=True)


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def full(init, tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "run"
    _finetune(init, out, "--iterations", "3", "--params", "head")
    return out


def test_writes_its_files_and_a_card_with_the_recipe(full, init):
    progress = json.loads((full / "progress.json").read_text())
    assert [it["iteration"] for it in progress["iterations"]] == [0, 1, 2]
    for it in progress["iterations"]:
        assert set(it) >= {"fitness", "validation", "x_greedy", "wall_s", "worlds"}
        assert it["step_norm"] > 0
    assert len(progress["validation_greedy"]) == 2 and progress["initial"]["x_greedy"] > 0
    assert sorted(p.name for p in (full / "state").iterdir()) == ["3.pt"]
    card = json.loads((full / "model.json").read_text())
    assert card["training"]["recipe"] == "DAgger from the planner"
    assert card["finetune"]["iterations"] == 3 and card["finetune"]["arguments"]["params"] == "head"
    # Only the head moved; the rest is the initial network's.
    start, now = _weights(init), _weights(full / "model.pt")
    moved = {k for k in start if not torch.equal(start[k], now[k])}
    assert moved and all(k.startswith("head.") for k in moved)
    best = json.loads((full / "best.json").read_text())["finetune"]["validation_x_greedy"]
    assert best == min([progress["initial"]["x_greedy"]]
                       + [it["x_greedy"] for it in progress["iterations"]])


def test_resume_is_bit_identical_and_a_rerun_is_deterministic(full, init, tmp_path):
    _finetune(init, tmp_path / "a", "--iterations", "1", "--params", "head")
    # A resumed run takes its settings from progress.json, whatever is passed again.
    assert main(["finetune", "--init", "elsewhere.pt", "--out", str(tmp_path / "a"), "--resume",
                 "--iterations", "3", "--no-progress"]) == 0
    _finetune(init, tmp_path / "b", "--iterations", "3", "--params", "head")
    for run in ("a", "b"):
        assert _same(_weights(tmp_path / run / "model.pt"), _weights(full / "model.pt"))
        assert _same(_weights(tmp_path / run / "best.pt"), _weights(full / "best.pt"))
        got = json.loads((tmp_path / run / "progress.json").read_text())["iterations"]
        want = json.loads((full / "progress.json").read_text())["iterations"]
        assert [{k: v for k, v in it.items() if k != "wall_s"} for it in got] == \
               [{k: v for k, v in it.items() if k != "wall_s"} for it in want]


def test_fitted_model_loads_and_follows_a_relabelling(full):
    sc = randomized(21, n_robots=9, horizon=0.2)
    policy = load_gnn(full / "model.pt", sc)
    env = TOCCParallelEnv(sc, n_neighbors=6, risk_map=4)
    obs, _ = env.reset(seed=2)
    for _ in range(6):   # past the first call, which sees no centroid velocity
        obs, *_ = env.step(policy(obs))
    block = np.stack([obs[a] for a in env.agents]).astype(np.float32)
    perm = np.random.default_rng(0).permutation(len(block))

    def act(b):
        src, dst = neighbour_graph(b, policy.layout)
        with torch.no_grad():
            return policy.net(torch.as_tensor(b), torch.as_tensor(src),
                              torch.as_tensor(dst)).numpy()

    np.testing.assert_allclose(act(block[perm]), act(block)[perm], rtol=1e-5, atol=1e-6)


def test_tuned_parameters_and_ranks():
    net = CoverageGNN(ObservationLayout(), hidden=8, rounds=1)
    assert tuned_names(net, "last") == ["head.2.weight", "head.2.bias"]
    assert tuned_names(net, "bias") == ["head.2.bias"]
    assert tuned_names(net, "all") == [n for n, _ in net.named_parameters()]
    np.testing.assert_allclose(centered_ranks(np.array([3.0, -1.0, 7.0])), [0.0, -0.5, 0.5])


@pytest.mark.parametrize("extra, message", [
    (["--sigma", "-0.1"], "--sigma must be > 0"),
    (["--pairs", "0"], "--pairs must be ≥ 1"),
    (["--paper-fraction", "2"], "--paper-fraction"),
])
def test_bad_arguments_are_refused(init, tmp_path, extra, message):
    with pytest.raises(SystemExit, match=message):
        _finetune(init, tmp_path / "out", *extra)


def test_bad_init_and_out_are_refused(init, tmp_path):
    with pytest.raises(SystemExit) as exc:   # argparse: --init is required
        main(["finetune", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    with pytest.raises(SystemExit, match="does not exist"):
        _finetune(tmp_path / "missing.pt", tmp_path / "x")
    from agents.policies import MODELS_DIR
    with pytest.raises(SystemExit, match="gnn-policy"):   # a PPO card, not a GNN
        _finetune(MODELS_DIR / "ppo_shared.json", tmp_path / "x")
    with pytest.raises(SystemExit, match="does not exist"):
        main(["finetune", "--init", str(init), "--out", str(tmp_path / "none"), "--resume"])
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "progress.json").write_text("{}")
    with pytest.raises(SystemExit, match="holds a run already"):
        _finetune(init, tmp_path / "used")


def test_episodes_score_the_model_as_it_loads(tmp_path):
    """The tuned network reads its observation as the saved model does (its ``inputs``): the
    cost of an episode in ``tocc finetune`` is the loaded policy's."""
    from agents.benchmark_run import observation_options
    from agents.finetune import _config
    from agents.gnn_policy import read_gnn
    from agents.imitation import episode_cost
    from tocc_env.rollout import run_episode
    torch.manual_seed(3)
    net = CoverageGNN(ObservationLayout(n_neighbors=6, risk_map=4), hidden=16, rounds=2,
                      greedy_radius=0.01, inputs="local")
    path = save_gnn(net, tmp_path / "local", action_repeat=5)
    _, card = read_gnn(path)
    world = randomized(4, n_robots=5, horizon=2.0)
    policy = load_gnn(path, world)
    want = run_episode(TOCCParallelEnv(world, **observation_options(policy)), policy, seed=7)
    assert episode_cost(world, 7, net.state_dict(), _config(card)) == want.mean_time_cost


def test_relocation_models_are_tuned_and_keep_their_decision_rule(tmp_path):
    """A relocation model is tuned on the team reward like an action model: its episodes cost
    what the loaded policy's do, only the head's last layer moves, and the tuned card keeps the
    threshold, plan period and flight radius it acts with."""
    from agents.benchmark_run import observation_options
    from agents.finetune import _config
    from agents.gnn import RelocationGNN
    from agents.gnn_policy import RelocationPolicy, read_gnn
    from agents.imitation import episode_cost
    from tocc_env.rollout import run_episode
    torch.manual_seed(5)
    decision = {"threshold": 0.001, "replan_period": 0.5, "radius": 0.5}
    init = save_gnn(RelocationGNN(ObservationLayout(risk_map=4), hidden=8), tmp_path / "r",
                    action_repeat=5, extra=decision)
    _, card = read_gnn(init)
    world = randomized(4, n_robots=5, horizon=2.0)
    policy = load_gnn(init, world)
    want = run_episode(TOCCParallelEnv(world, **observation_options(policy)), policy, seed=7)
    assert episode_cost(world, 7, _weights(init), _config(card)) == want.mean_time_cost
    # It relocates: not greedy's episode.
    assert episode_cost(world, 7, None, _config(card)) != want.mean_time_cost

    _finetune(init, tmp_path / "ft", "--iterations", "2")
    tuned = json.loads((tmp_path / "ft" / "model.json").read_text())
    assert tuned["head"] == "relocation" and {k: tuned[k] for k in decision} == decision
    start, now = _weights(init), _weights(tmp_path / "ft" / "model.pt")
    assert {k for k in start if not torch.equal(start[k], now[k])} == {"head.2.weight",
                                                                         "head.2.bias"}
    tuned_policy = load_gnn(tmp_path / "ft" / "model.pt", world)
    assert isinstance(tuned_policy, RelocationPolicy) and tuned_policy.threshold == 0.001
    progress = json.loads((tmp_path / "ft" / "progress.json").read_text())
    parts = progress["iterations"][-1]["validation_parts"]
    assert set(parts) == {"paper", "worlds", "x_greedy"}
