"""The relocation agent (RelocationGNN, RelocationPolicy, ``tocc imitate --head relocation``):
relabelling the robots relabels its choices, one model runs for any team size within
‖u_i‖ ≤ v_i, flights end at their targets, the card round-trips, and training resumes to the
bit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agents.benchmark_run import observation_options
from agents.checkpoints import ModelLoadError, load_checkpoint
from agents.gnn import RelocationGNN, neighbour_graph
from agents.gnn_policy import RelocationPolicy, load_gnn, read_gnn, save_gnn
from tocc_env.observation import ObservationLayout
from tocc_env.parallel_env import TOCCParallelEnv
from tocc_env.scenarios import randomized, randomized_obstacles

LAYOUT = ObservationLayout(n_neighbors=6, risk_map=4)


def _net(seed: int = 0, layout: ObservationLayout = LAYOUT) -> RelocationGNN:
    torch.manual_seed(seed)
    return RelocationGNN(layout, hidden=16, rounds=2, inputs="local")


def _eager(net: RelocationGNN, scenario, **options) -> RelocationPolicy:
    """A policy that leaves greedy whenever its network prefers a block (threshold −1)."""
    return RelocationPolicy(net, scenario, action_repeat=5, threshold=-1.0, **options)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_choices_follow_a_relabelling(seed):
    sc = randomized(30 + seed, n_robots=9, horizon=3.0)
    env = TOCCParallelEnv(sc, **observation_options(_eager(_net(seed), sc)))
    plain, relabelled = _eager(_net(seed), sc, replan_period=0.5), _eager(_net(seed), sc,
                                                                         replan_period=0.5)
    perm = np.random.default_rng(seed).permutation(sc.n_robots)
    obs, _ = env.reset(seed=seed)
    flew = False
    while env.agents:
        block = np.stack([obs[a] for a in env.agents])
        actions = plain.act(block)
        np.testing.assert_allclose(relabelled.act(block[perm]), actions[perm], atol=1e-6)
        np.testing.assert_array_equal(relabelled.flying, plain.flying[perm])
        flew |= bool(plain.flying.any())
        obs, *_ = env.step(dict(zip(env.agents, actions)))
    assert flew


@pytest.mark.parametrize("n", [2, 16, 64])
def test_one_model_for_any_team_within_the_speed_bound(tmp_path, n):
    path = save_gnn(_net(3, ObservationLayout(n_neighbors=6, risk_map=8)), tmp_path / "tiny",
                    action_repeat=5, extra={"threshold": -1.0, "replan_period": 0.1})
    sc = randomized(11, n_robots=n, horizon=0.4)
    policy = load_checkpoint(path, sc, trust=True)
    assert isinstance(policy, RelocationPolicy)
    env = TOCCParallelEnv(sc, **observation_options(policy))
    obs, _ = env.reset(seed=1)
    policy.reset()
    while env.agents:
        actions = policy(obs)
        assert set(actions) == set(env.agents)
        assert max(np.linalg.norm(a) for a in actions.values()) <= 1.0 + 1e-6
        obs, *_ = env.step(actions)
    assert policy.flying.any()


def test_flights_go_at_top_speed_and_end_at_their_targets():
    sc = randomized(5, n_robots=6, horizon=20.0)
    policy = _eager(_net(4), sc, replan_period=1.0)
    env = TOCCParallelEnv(sc, **observation_options(policy))
    obs, _ = env.reset(seed=0)
    ended = 0
    while env.agents:
        before = policy.targets
        actions = policy.act(np.stack([obs[a] for a in env.agents]))
        p = env.sim.positions
        after = policy.targets
        went = ~np.isnan(after[:, 0])
        # A robot in flight goes straight at its target at top speed until within 1 m of it
        # (to the float32 rounding of the position it observes).
        to = after[went] - p[went]
        np.testing.assert_allclose(actions[went], to / np.linalg.norm(to, axis=1)[:, None],
                                   atol=1e-5)
        done = ~np.isnan(before[:, 0]) & ~went
        assert (np.linalg.norm(before[done] - p[done], axis=1) <= 1.0 + 1e-4).all()
        ended += int(done.sum())
        obs, *_ = env.step(dict(zip(env.agents, actions)))
    assert ended > 0


def test_card_round_trips_and_what_it_cannot_fly_is_refused(tmp_path):
    net = _net(7)
    path = save_gnn(net, tmp_path / "m", action_repeat=5,
                    extra={"threshold": 0.02, "replan_period": 3.0})
    again, card = read_gnn(path)
    assert isinstance(again, RelocationGNN) and card["head"] == "relocation"
    for (k, a), b in zip(net.state_dict().items(), again.state_dict().values()):
        assert torch.equal(a, b), k
    policy = load_gnn(path, randomized(2, n_robots=4))
    assert (policy.threshold, policy.replan_period) == (0.02, 3.0)
    with pytest.raises(ValueError, match="obstacles or a non-convex area"):
        load_gnn(path, randomized_obstacles(3, n_robots=4))
    card["head"] = "value"
    path.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelLoadError, match="unknown head 'value'"):
        read_gnn(path)
    with pytest.raises(ValueError, match="risk_map > 0"):
        RelocationGNN(ObservationLayout(risk_map=0))
    with pytest.raises(ValueError, match="replan_period must be > 0, got 0.0"):
        RelocationPolicy(net, randomized(2, n_robots=4), action_repeat=5, replan_period=0.0)
    with pytest.raises(ValueError, match="threshold must be finite, got nan"):
        RelocationPolicy(net, randomized(2, n_robots=4), action_repeat=5, threshold=np.nan)
    card["head"] = "relocation"
    card["radius"] = 2.5
    path.with_suffix(".json").write_text(json.dumps(card))
    assert load_gnn(path, randomized(2, n_robots=4)).radius == 2.5


TINY = ["imitate", "--head", "relocation", "--epochs", "2", "--workers", "1", "--no-progress",
        "--sizes", "2", "4", "--neighbors", "3", "--risk-map", "2", "--hidden", "8",
        "--horizon", "0.3", "--replan-period", "0.1", "--label-robots", "3",
        "--validation-starts", "1", "--episodes", "2"]


def test_imitate_relocation_trains_and_resumes_to_the_bit(tmp_path):
    from agents.cli import main
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(TINY + ["--iterations", "2", "--out", str(whole)]) == 0
    assert main(TINY + ["--iterations", "1", "--out", str(parts)]) == 0
    assert main(["imitate", "--out", str(parts), "--resume", "--iterations", "2", "--workers",
                 "1", "--no-progress"]) == 0
    a, card = read_gnn(whole / "model.pt")
    b, _ = read_gnn(parts / "model.pt")
    assert isinstance(a, RelocationGNN) and (card["threshold"], card["radius"]) == (0.01, 1.0)
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(x, y), k
    data = np.load(whole / "data" / "iter_0.npz")
    labels = data["act"]
    # A row per robot and plan moment, a gain (at most 1; NaN outside Q) per block of 2².
    assert labels.shape == (data["sizes"].sum(), 4) and len(data["sizes"]) >= 2 * 3
    assert np.nanmax(labels) <= 1.0 and np.isfinite(labels).any()


def test_imitate_labels_with_the_teacher_it_is_given(tmp_path):
    """``--teacher-future present`` reaches the planner that labels (its gains differ from the
    known future's on the same states) and is recorded; a run recorded before the option
    existed resumes with the known future."""
    from agents.cli import main
    from agents.imitation import _BEFORE_OPTION
    labels = {}
    for future in ("known", "present"):
        out = tmp_path / future
        assert main(TINY + ["--iterations", "1", "--teacher-future", future, "--horizon", "3",
                            "--replan-period", "1", "--out", str(out)]) == 0
        recorded = json.loads((out / "progress.json").read_text())["arguments"]
        assert recorded["teacher_future"] == future
        labels[future] = np.load(out / "data" / "iter_0.npz")["act"]
    # Iteration 0 is the teacher's own episode: the same states, labelled by two models.
    assert labels["known"].shape == labels["present"].shape
    assert not np.allclose(labels["known"], labels["present"], equal_nan=True)
    assert _BEFORE_OPTION["teacher_future"] == "known"


def test_imitate_with_the_risk_rate_trains_a_model_that_reads_it(tmp_path):
    """``--risk-rate`` reaches the recorded observations, the card and the loaded policy's env
    options; runs recorded before the option existed resume without it."""
    from agents.cli import main
    from agents.imitation import _BEFORE_OPTION
    out = tmp_path / "rated"
    assert main(TINY + ["--iterations", "1", "--risk-rate", "--out", str(out)]) == 0
    assert json.loads((out / "progress.json").read_text())["arguments"]["risk_rate"] is True
    layout = ObservationLayout(n_neighbors=3, risk_map=2, risk_rate=True)
    assert np.load(out / "data" / "iter_0.npz")["obs"].shape[1] == layout.size
    net, card = read_gnn(out / "model.pt")
    assert card["risk_rate"] is True and net.layout == layout
    sc = randomized(4, n_robots=3, horizon=0.5)
    policy = load_gnn(out / "model.pt", sc)
    assert observation_options(policy)["risk_rate"] is True
    env = TOCCParallelEnv(sc, **observation_options(policy))
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, *_ = env.step(policy(obs))
    assert _BEFORE_OPTION["risk_rate"] is False
    plain, _ = TOCCParallelEnv(sc, n_neighbors=3, risk_map=2).reset(seed=0)
    with pytest.raises(ValueError, match=r"reads observations of 31 entries .*risk_rate=True.*"
                                         r"shape \(3, 27\).*observation_options"):
        policy(plain)


@pytest.mark.parametrize("extra, message", [
    (["--risk-map", "0"], "it needs --risk-map ≥ 1"),
    (["--finish-flights"], "--finish-flights is for --head action"),
    (["--greedy-radius", "0"], "--greedy-radius > 0"),
    (["--threshold", "-0.1"], "--threshold must be ≥ 0"),
    (["--replan-period", "0"], "--replan-period must be > 0"),
    (["--label-robots", "0"], "--label-robots must be ≥ 1"),
])
def test_imitate_relocation_refuses_what_cannot_make_a_run(tmp_path, extra, message):
    from agents.cli import main
    with pytest.raises(SystemExit, match=message):
        main(TINY + extra + ["--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()


def test_shipped_agent_runs_any_team_and_follows_a_relabelling():
    from agents import load_policy
    for n in (2, 16, 64):
        sc = randomized(12, n_robots=n, horizon=0.3)
        policy = load_policy("gnn_relocate", sc)
        assert isinstance(policy, RelocationPolicy) and policy.threshold == 0.03
        env = TOCCParallelEnv(sc, **observation_options(policy))
        obs, _ = env.reset(seed=2)
        while env.agents:
            actions = policy(obs)
            assert max(np.linalg.norm(a) for a in actions.values()) <= 1.0 + 1e-6
            obs, *_ = env.step(actions)
    sc = randomized(21, n_robots=9)
    policy = load_policy("gnn_relocate", sc)
    env = TOCCParallelEnv(sc, **observation_options(policy))
    obs, _ = env.reset(seed=2)
    block = np.stack([obs[a] for a in env.agents]).astype(np.float32)
    perm = np.random.default_rng(0).permutation(len(block))

    def gains(b: np.ndarray) -> np.ndarray:
        return policy.gains(b, *neighbour_graph(b, policy.layout), env.sim.positions, 0.0)[0]

    np.testing.assert_allclose(gains(block[perm]), gains(block)[perm], rtol=1e-5, atol=1e-7)
