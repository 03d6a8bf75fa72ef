"""The message-passing agent (issue 11): the risk map it reads, the graph it talks over, its
invariance to relabelling, one model for every team size, and DAgger's files and resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from agents.benchmark_run import observation_options
from agents.checkpoints import ModelLoadError, load_checkpoint
from agents.gnn import CoverageGNN, neighbour_graph
from agents.gnn_policy import load_gnn, read_gnn, save_gnn
from agents.imitation import Decisions, fit, training_world, validation_ratios, validation_set
from tocc_env.observation import ObservationLayout
from tocc_env.parallel_env import TOCCParallelEnv
from tocc_env.paths import LinearPath
from tocc_env.risk import RiskObject
from tocc_env.scenario import Scenario
from tocc_env.scenarios import paper, randomized


def _overlap(lo: np.ndarray, hi: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Length of [lo_k, hi_k] ∩ [edges_c, edges_c+1] for every block k and grid cell c."""
    return np.clip(np.minimum(hi[:, None], edges[None, 1:])
                   - np.maximum(lo[:, None], edges[None, :-1]), 0.0, None)


def _reference_map(p: np.ndarray, side: float, density: np.ndarray, m: int) -> np.ndarray:
    """The risk map by exact overlaps of each block with each grid cell (no summed-area table)."""
    n = density.shape[0]
    edges = np.linspace(0.0, side, n + 1)
    w = 2.0 * side / m
    lo_x = p[0] - side + w * np.arange(m)
    lo_y = p[1] - side + w * np.arange(m)
    wx = _overlap(lo_x, lo_x + w, edges)          # (M blocks along x, n columns)
    wy = _overlap(lo_y, lo_y + w, edges)          # (M blocks along y, n rows)
    return (wy @ density @ wx.T) / (w * w) / density.max()


@settings(max_examples=40, deadline=None)
@given(x=st.floats(0.0, 100.0), y=st.floats(0.0, 100.0), m=st.integers(1, 9),
       seed=st.integers(0, 10_000))
def test_risk_map_is_the_exact_block_mean(x, y, m, seed):
    sc = randomized(seed, n_robots=2)
    density = sc.risk.grid(1.7)
    layout = ObservationLayout(risk_map=m)
    got = layout.maps(np.array([[x, y], [y, x]]), sc.side, density)
    for i, p in enumerate(([x, y], [y, x])):
        want = _reference_map(np.array(p), sc.side, density, m)
        np.testing.assert_allclose(got[i].reshape(m, m), want, rtol=1e-5, atol=1e-6)


def test_risk_map_is_continuous_in_the_position():
    sc = paper()
    density = sc.risk.grid(0.0)
    layout = ObservationLayout(risk_map=8)
    a = layout.maps(np.array([[37.0, 52.0]]), sc.side, density)
    b = layout.maps(np.array([[37.0 + 1e-6, 52.0]]), sc.side, density)
    assert np.abs(a - b).max() < 1e-5


def test_risk_map_in_the_env_and_defaults_unchanged():
    plain = TOCCParallelEnv("paper")
    mapped = TOCCParallelEnv("paper", risk_map=6)
    a, _ = plain.reset(seed=4)
    b, _ = mapped.reset(seed=4)
    assert plain.layout.size == ObservationLayout().size
    assert mapped.layout.size == plain.layout.size + 36
    for agent in a:
        np.testing.assert_array_equal(b[agent][:plain.layout.size], a[agent])
        entry = b[agent][mapped.layout.slices["risk_map"]]
        assert entry.shape == (36,) and entry.min() >= 0.0 and entry.max() <= 1.0
    # The whole of Q is always in the window: the mean over all blocks is the mean ψ over Q / 4.
    sim = mapped.sim
    whole = b["robot_0"][mapped.layout.slices["risk_map"]].mean() * 4 * sim.density.max()
    assert math.isclose(whole, sim.density.mean(), rel_tol=1e-5)


def test_risk_map_refused_where_it_cannot_be_built():
    with pytest.raises(ValueError, match="risk_map"):
        TOCCParallelEnv("paper", risk_map=4, sensing_radius=30.0)
    with pytest.raises(ValueError, match="risk_map"):
        ObservationLayout(risk_map=-1)


def test_risk_rate_is_each_blocks_change_over_the_last_step():
    mapped = TOCCParallelEnv("paper", risk_map=6)
    rated = TOCCParallelEnv("paper", risk_map=6, risk_rate=True)
    a, _ = mapped.reset(seed=4)
    b, _ = rated.reset(seed=4)
    entry = rated.layout.slices["risk_rate"]
    assert rated.layout.size == mapped.layout.size + 36
    assert all(np.all(b[agent][entry] == 0.0) for agent in b)   # no earlier look yet
    rng = np.random.default_rng(0)
    for _ in range(4):
        act = {agent: rng.uniform(-1, 1, 2).astype(np.float32) for agent in a}
        a, *_ = mapped.step(act)
        b, *_ = rated.step(act)
    sc, sim = rated.sim.scenario, rated.sim
    now, before = sc.risk.grid(sim.time), sc.risk.grid(sim.time - sc.step_period)
    scale = sc.side / max(sc.speeds) / sc.step_period
    for i, agent in enumerate(a):
        np.testing.assert_array_equal(b[agent][:mapped.layout.size], a[agent])
        # Both looks at the present position, on the present peak: the field's change alone.
        want = (_reference_map(sim.positions[i], sc.side, now, 6) * now.max()
                - _reference_map(sim.positions[i], sc.side, before, 6) * before.max()
                ) / now.max() * scale
        np.testing.assert_allclose(b[agent][entry].reshape(6, 6), want, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(sim.observations(), np.stack([b[agent] for agent in b]))


@pytest.mark.parametrize("velocity", [(3.0, 0.0), (0.0, -3.0)])
def test_risk_rate_shows_where_the_mass_goes(velocity):
    # One bump moving at constant velocity, far from the walls: the blocks' mass moves with it
    # and none is made or lost, so the rate's first moment points along the velocity.
    bump = RiskObject(5.0, 8.0, LinearPath((50.0, 50.0), velocity, bounce=False))
    sc = Scenario(name="one-bump", side=100.0, speeds=(10.0, 10.0), base_risk=0.01,
                  objects=(bump,), initial_positions=((30.0, 30.0), (70.0, 70.0)),
                  disturbance=0.0, dt=0.05, horizon=10.0, resolution=100)
    env = TOCCParallelEnv(sc, risk_map=8, risk_rate=True)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step({agent: np.zeros(2, dtype=np.float32) for agent in obs})
    centres = env.layout.map_centres(sc.side)
    for agent in obs:
        rate = obs[agent][env.layout.slices["risk_rate"]].astype(float)
        assert abs(rate.sum()) < 1e-3 * np.abs(rate).sum()
        moment = rate @ centres
        direction = np.array(velocity) / np.linalg.norm(velocity)
        assert moment @ direction > 0.99 * np.linalg.norm(moment)


def test_risk_rate_refused_where_it_cannot_be_built():
    with pytest.raises(ValueError, match="risk_map > 0"):
        ObservationLayout(risk_rate=True)
    with pytest.raises(TypeError, match="risk_rate must be True or False"):
        ObservationLayout(risk_map=4, risk_rate=1)
    with pytest.raises(ValueError, match="risk_map"):
        TOCCParallelEnv("paper", risk_map=4, risk_rate=True, sensing_radius=30.0)
    layout, sc = ObservationLayout(risk_map=4, risk_rate=True), paper()
    with pytest.raises(ValueError, match="previous density has shape"):
        layout.rates(np.zeros((1, 2)), sc.side, sc.risk.grid(0.0), np.zeros((3, 3)), 0.01, 1.0)
    env = TOCCParallelEnv("paper", risk_map=4, risk_rate=True)
    env.reset(seed=0)
    sim = env.sim
    with pytest.raises(ValueError, match="needs density="):
        layout.fill_risk(np.zeros((1, layout.size), np.float32), np.zeros((1, 2)), np.ones(1),
                         sc.side, None, None, 0.01)
    with pytest.raises(ValueError, match="needs previous_density"):
        layout.build(positions=sim.positions, speeds=sc.speeds_array, side=sc.side,
                     horizon=sc.horizon, time=0.0, centroids=sim.stats.centroid,
                     prev_centroids=sim.stats.centroid, period=sc.step_period,
                     mass=sim.stats.mass, cost=sim.stats.cost, adjacency=sim.stats.adjacency,
                     dispatched=sim.dispatched, density=sim.density)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 9), m=st.sampled_from([2, 5, 8]),
       rate=st.booleans(), t=st.floats(0.0, 60.0))
def test_the_env_writes_risk_entries_as_maps_and_rates_give_them(seed, n, m, rate, t):
    # fill_risk (the env's per-step path) shares one float64 map of ψ now between both entries:
    # it must be the public maps() and rates() to the bit, positions outside Q included.
    rng = np.random.default_rng(seed)
    sc = paper()
    layout = ObservationLayout(risk_map=m, risk_rate=rate)
    pos = rng.uniform(-0.2 * sc.side, 1.2 * sc.side, (n, 2))
    now, before = sc.risk.grid(t + sc.step_period), sc.risk.grid(t)
    speeds = np.append(rng.uniform(0.5, 2.5, n - 1), 2.5)   # the rate's top speed: 2.5
    obs = np.full((n, layout.size), np.nan, dtype=np.float32)
    layout.fill_risk(obs, pos, speeds, sc.side, now, before, sc.step_period)
    assert np.array_equal(obs[:, layout.slices["risk_map"]], layout.maps(pos, sc.side, now))
    if rate:
        assert np.array_equal(obs[:, layout.slices["risk_rate"]],
                              layout.rates(pos, sc.side, now, before, sc.step_period, 2.5))
    assert np.isnan(obs[:, :layout.slices["risk_map"].start]).all()   # nothing else written


def test_a_controller_refuses_observations_of_another_layout():
    from baselines import make_policy
    env = TOCCParallelEnv("paper", n_neighbors=6, risk_map=4)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"'greedy' reads observations of 27 entries .*got "
                                         r"\(51,\): build it with layout=env.layout"):
        make_policy("greedy", env.scenario)(obs)
    make_policy("greedy", env.scenario, layout=env.layout)(obs)


def test_validation_greedy_is_the_benchmarks_greedy():
    # tocc imitate scores greedy in the learner's env (6 neighbours, a risk map): it must act
    # as greedy does in the default env, to the bit.
    from agents.imitation import episode_cost
    from baselines import make_policy
    from tocc_env.rollout import run_episode
    world = randomized(21, n_robots=16, horizon=2.0)
    plain = TOCCParallelEnv(world)
    want = run_episode(plain, make_policy("greedy", world), seed=3).mean_time_cost
    got = episode_cost(world, 3, None, {"neighbors": 6, "risk_map": 8, "risk_rate": True})
    assert got == want


def _team(n: int, seed: int = 3) -> tuple[TOCCParallelEnv, np.ndarray]:
    env = TOCCParallelEnv(randomized(seed, n_robots=n), n_neighbors=6, risk_map=4)
    obs, _ = env.reset(seed=seed)
    return env, np.stack([obs[a] for a in env.agents])


@pytest.mark.parametrize("n", [2, 5, 12])
def test_graph_is_the_observed_neighbours(n):
    env, block = _team(n)
    src, dst = neighbour_graph(block, env.layout)
    got = np.zeros((n, n), dtype=bool)
    got[dst, src] = True
    # Independent: the K nearest Voronoi neighbours from the sim's adjacency, made symmetric.
    adj = env.sim.stats.adjacency
    pos = env.sim.positions
    want = np.zeros((n, n), dtype=bool)
    for i in range(n):
        nbrs = [j for j in np.argsort(np.linalg.norm(pos - pos[i], axis=1), kind="stable")
                if j != i and adj[i, j]][:6]
        want[i, nbrs] = True
    want |= want.T
    np.testing.assert_array_equal(got, want)


def _net(layout: ObservationLayout, seed: int = 0, inputs: str = "side") -> CoverageGNN:
    torch.manual_seed(seed)
    return CoverageGNN(layout, hidden=16, rounds=2, inputs=inputs)


@pytest.mark.parametrize("inputs", ["side", "local"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_actions_follow_a_relabelling(seed, inputs):
    env, block = _team(9, seed)
    net = _net(env.layout, seed, inputs)
    policy_actions = _actions(net, block, env.layout)
    perm = np.random.default_rng(seed).permutation(len(block))
    relabelled = _actions(net, block[perm], env.layout)
    np.testing.assert_allclose(relabelled, policy_actions[perm], rtol=1e-5, atol=1e-6)


def _actions(net: CoverageGNN, block: np.ndarray, layout: ObservationLayout) -> np.ndarray:
    src, dst = neighbour_graph(block, layout)
    with torch.no_grad():
        return net(torch.as_tensor(block), torch.as_tensor(src), torch.as_tensor(dst)).numpy()


def test_shipped_agent_follows_a_relabelling():
    from agents import load_policy
    sc = randomized(21, n_robots=9)
    policy = load_policy("gnn_dagger", sc)
    env = TOCCParallelEnv(sc, **observation_options(policy))
    obs, _ = env.reset(seed=2)
    for _ in range(3):   # past the first call, which sees no centroid velocity
        obs, *_ = env.step(policy(obs))
    block = np.stack([obs[a] for a in env.agents]).astype(np.float32)
    perm = np.random.default_rng(0).permutation(len(block))
    np.testing.assert_allclose(_actions(policy.net, block[perm], policy.layout),
                               _actions(policy.net, block, policy.layout)[perm],
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("shipped", [False, True])
def test_one_model_for_2_16_and_64_robots(tmp_path, shipped):
    layout = ObservationLayout(n_neighbors=6, risk_map=8)
    path = save_gnn(_net(layout), tmp_path / "tiny", action_repeat=5)
    for n in (2, 16, 64):
        sc = randomized(11, n_robots=n, horizon=0.2)
        if shipped:
            from agents import load_policy
            policy = load_policy("gnn_dagger", sc)
        else:
            policy = load_checkpoint(path, sc, trust=True)
        env = TOCCParallelEnv(sc, **observation_options(policy))
        obs, _ = env.reset(seed=1)
        policy.reset()
        for _ in range(3):
            actions = policy(obs)
            assert set(actions) == set(env.agents)
            assert all(a.shape == (2,) and np.all(np.abs(a) <= 1.0) for a in actions.values())
            obs, *_ = env.step(actions)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(2, 40), seed=st.integers(0, 10_000), scale=st.floats(0.05, 20.0))
def test_local_inputs_do_not_see_the_length_scale(n, seed, scale):
    """With ``inputs="local"`` a team whose every offset is c times longer and whose shares are c²
    times larger (what a team of N/c² robots looks like) reads the same: the local length
    absorbs c. The same scaling moves the ``"side"`` inputs."""
    _, block = _team(n, seed)
    layout = ObservationLayout(n_neighbors=6, risk_map=4)
    s = layout.slices
    scaled = block.astype(np.float64).copy()
    nb = scaled[:, s["neighbors"]].reshape(n, 6, 4)
    nb[..., :2] *= scale
    scaled[:, s["neighbors"]] = nb.reshape(n, -1)
    scaled[:, s["centroid_offset"]] *= scale
    scaled[:, s["mass_share"]] *= scale ** 2
    scaled[:, s["cost_share"]] *= scale ** 2
    local = CoverageGNN(layout, inputs="local")
    x, ell = local.read(torch.as_tensor(block, dtype=torch.float64))
    y, ell_scaled = local.read(torch.as_tensor(scaled))
    # A robot that lists no neighbour (its cell empty, say) measures in the side, which c moves.
    heard = block[:, s["neighbors"]].reshape(n, 6, 4)[:, :, 3].any(axis=1)
    assert heard.any()
    x, y = x[torch.as_tensor(heard)], y[torch.as_tensor(heard)]
    np.testing.assert_allclose(ell_scaled.numpy()[heard], scale * ell.numpy()[heard], rtol=1e-12)
    keep = np.ones(layout.size, dtype=bool)
    for share in ("mass_share", "cost_share"):
        keep[s[share]] = False
        col = s[share].start
        # Compared where neither share is clamped as an empty cell's.
        full = np.minimum(block[heard, col], scaled[heard, col]) > 1e-8
        np.testing.assert_allclose(y.numpy()[full, col], x.numpy()[full, col], atol=1e-9)
    np.testing.assert_allclose(y.numpy()[:, keep], x.numpy()[:, keep], rtol=1e-9, atol=1e-12)
    side_x, _ = CoverageGNN(layout).read(torch.as_tensor(scaled))
    np.testing.assert_array_equal(side_x.numpy(), scaled)


def test_local_inputs_are_finite_for_lone_robots_and_empty_cells():
    layout = ObservationLayout(n_neighbors=6, risk_map=4)
    _, block = _team(3)
    block[0, layout.slices["neighbors"]] = 0.0          # lists no neighbour: ℓ is the side
    block[1, layout.slices["mass_share"]] = 0.0         # an empty cell
    block[1, layout.slices["cost_share"]] = 0.0
    x, ell = CoverageGNN(layout, inputs="local").read(torch.as_tensor(block))
    assert torch.isfinite(x).all() and ell[0] == 1.0
    with pytest.raises(ValueError, match="inputs must be one of"):
        CoverageGNN(layout, inputs="global")


@pytest.mark.parametrize("inputs", ["side", "local"])
def test_saved_model_round_trips_and_bad_cards_are_named(tmp_path, inputs):
    layout = ObservationLayout(n_neighbors=6, risk_map=4)
    net = _net(layout, 5, inputs)
    path = save_gnn(net, tmp_path / "m", action_repeat=5, extra={"note": "x"})
    again, card = read_gnn(path)
    assert card["note"] == "x" and card["format"] == "tocc_env.gnn-policy/1"
    assert again.inputs == card["inputs"] == inputs
    for (k, a), b in zip(net.state_dict().items(), again.state_dict().values()):
        assert torch.equal(a, b), k
    card["risk_map"] = 5
    path.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelLoadError, match="does not fit"):
        read_gnn(path)
    path.with_suffix(".json").write_text("{")
    with pytest.raises(ModelLoadError, match="unreadable"):
        read_gnn(path)
    save_gnn(net, tmp_path / "m", action_repeat=5)
    with pytest.raises(ValueError, match="range-limited"):
        load_gnn(path, paper(sensing_radius=30.0))


def test_fit_learns_a_planner_like_rule():
    """Imitation fits an action that depends on the neighbours (a target the own observation
    alone does not give): the loss falls well below the labels' variance."""
    env, _ = _team(6)
    layout = env.layout
    data = Decisions()
    rng = np.random.default_rng(0)
    blocks, labels = [], []
    for k in range(40):
        env.reset(seed=100 + k)
        block = env.sim.observations().copy()
        pos = block[:, layout.slices["position"]]
        src, dst = neighbour_graph(block, layout)
        centre = np.zeros_like(pos)
        np.add.at(centre, dst, pos[src])
        count = np.bincount(dst, minlength=len(block))[:, None]
        target = np.where(count > 0, centre / np.maximum(count, 1) - pos, 0.0)
        blocks.append(block)
        labels.append(np.tanh(5 * target).astype(np.float32))
    data.add(blocks, labels, layout)
    net = _net(layout)
    net.standardize_with(np.concatenate(blocks))
    variance = float(np.var(np.concatenate(labels)))
    loss = fit(net, data, epochs=60, batch=8, lr=3e-3, seed=int(rng.integers(100)))
    assert loss < 0.25 * variance


def test_imitate_writes_its_files_and_resumes_where_it_stopped(tmp_path):
    from agents.cli import main
    base = ["imitate", "--iterations", "2", "--episodes", "2", "--horizon", "0.3", "--epochs", "2",
            "--workers", "1", "--no-progress", "--sizes", "2", "4", "--neighbors", "3",
            "--risk-map", "2", "--hidden", "8", "--validation-starts", "0"]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(base + ["--out", str(whole)]) == 0
    stopped = base.copy()
    stopped[stopped.index("--iterations") + 1] = "1"
    assert main(stopped + ["--out", str(parts)]) == 0
    with pytest.raises(SystemExit, match="--resume"):
        main(stopped + ["--out", str(parts)])
    # A resumed run takes every setting but the total from progress.json, whatever is passed.
    assert main(["imitate", "--out", str(parts), "--resume", "--iterations", "2", "--workers", "1",
                 "--no-progress", "--episodes", "5", "--hidden", "16"]) == 0
    a, card = read_gnn(whole / "model.pt")
    b, _ = read_gnn(parts / "model.pt")
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(x, y), k
    progress = json.loads((whole / "progress.json").read_text())
    assert [it["iteration"] for it in progress["iterations"]] == [0, 1]
    assert [it["beta"] for it in progress["iterations"]] == [1.0, 0.5]
    assert progress["iterations"][1]["decisions"] > progress["iterations"][0]["decisions"] > 0
    assert card["training"]["iterations"] == 2
    assert sorted(p.name for p in (whole / "data").iterdir()) == ["iter_0.npz", "iter_1.npz"]


@given(st.lists(st.floats(1.0, 1e5), min_size=2, max_size=8), st.integers(0, 8),
       st.floats(0.5, 2.0))
def test_validation_ratios_weigh_the_paper_and_the_worlds_alike(greedy, n_paper, c):
    n_paper = min(n_paper, len(greedy))
    parts = validation_ratios([c * g for g in greedy], greedy, n_paper)
    # A learner c times greedy's cost everywhere scores c on every set and in all.
    assert parts["x_greedy"] == pytest.approx(c)
    assert ("paper" in parts) == (n_paper > 0)
    assert ("worlds" in parts) == (n_paper < len(greedy))
    # The worlds' score is a mean of ratios: one world 2× worse moves it by 1/len, whatever
    # its size.
    if n_paper < len(greedy):
        worse = [c * g for g in greedy]
        worse[-1] *= 2
        shift = validation_ratios(worse, greedy, n_paper)["worlds"] - parts["worlds"]
        assert shift == pytest.approx(c / (len(greedy) - n_paper))
    assert validation_ratios([], [], 0) == {}


def test_validation_worlds_are_of_the_training_family_and_never_trained_on():
    paper_part = validation_set(2, 0, seed=0, sizes=(2, 32), horizon=60.0)
    assert [s for _, s in paper_part] == [2000, 2001]
    worlds = validation_set(0, 6, seed=0, sizes=(3, 5), horizon=7.0)
    assert all(3 <= w.n_robots <= 5 and w.horizon == 7.0 for w, _ in worlds)
    train_starts = {training_world(i, seed, (3, 5), 0.0, 7.0)[1] for i in range(2000)
                    for seed in range(4)}
    assert not train_starts & {s for _, s in worlds}


def test_imitate_scores_every_seed_on_the_same_validation_worlds(tmp_path):
    from agents.cli import main
    base = ["imitate", "--iterations", "1", "--episodes", "1", "--horizon", "0.3", "--epochs",
            "1", "--workers", "1", "--no-progress", "--sizes", "2", "3", "--neighbors", "3",
            "--risk-map", "2", "--hidden", "8", "--validation-starts", "0",
            "--validation-worlds", "2"]
    runs = []
    for seed in (1, 2):
        assert main(base + ["--seed", str(seed), "--out", str(tmp_path / str(seed))]) == 0
        runs.append(json.loads((tmp_path / str(seed) / "progress.json").read_text()))
    assert runs[0]["greedy"] == runs[1]["greedy"] and len(runs[0]["greedy"]) == 2
    record = runs[0]["iterations"][0]
    ratios = np.divide(record["validation"], runs[0]["greedy"])
    assert record["x_greedy"] == pytest.approx(np.mean(ratios))
    assert record["x_greedy_worlds"] == record["x_greedy"] and record["x_greedy_paper"] is None
    assert (tmp_path / "1" / "best.pt").is_file()


@pytest.mark.parametrize("flag, value, message", [
    ("--episodes", "0", "--episodes must be ≥ 1"),
    ("--validation-worlds", "-1", "--validation-worlds must be ≥ 0"),
    ("--paper-fraction", "1.5", r"--paper-fraction must be in \[0, 1\]"),
    ("--lr", "0", "--lr must be > 0"),
])
def test_imitate_refuses_arguments_that_cannot_make_a_run(tmp_path, flag, value, message):
    from agents.cli import main
    with pytest.raises(SystemExit, match=message):
        main(["imitate", "--out", str(tmp_path / "run"), flag, value])
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name", ["gnn_dagger", "gnn_relocate"])
def test_shipped_agent_is_deterministic(name):
    from agents import load_policy
    from tocc_env.rollout import run_episode
    sc = randomized(8, n_robots=7, horizon=5.0)
    runs = []
    for _ in range(2):
        policy = load_policy(name, sc)
        env = TOCCParallelEnv(sc, **observation_options(policy))
        runs.append(run_episode(env, policy, seed=3).positions)
    np.testing.assert_array_equal(runs[0], runs[1])
