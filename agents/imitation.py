"""``tocc imitate``: DAgger from the privileged planner into the decentralized GNN agent.

    tocc imitate --out runs/gnn --iterations 6 --episodes 10 [--resume]

Iteration k rolls out ``--episodes`` episodes in which each decision is the planner's with
probability β_k = 0.5^k (the expert's own trajectories first, then more and more the learner's),
and records at every decision the planner's action for the state the team is in: the learner is
taught what to do where *it* goes, not only where the planner goes (Ross, Gordon and Bagnell
2011). The network is then fitted to everything recorded so far (warm-started from the previous
iteration), scored against greedy on validation starts of the paper's scenario (and, with
``--validation-worlds W``, on W randomized worlds of the training family, the same for every
``--seed``; the score is then the mean of the two sets' × greedy), and saved.

The planner flies a robot to a plan's target over seconds, a target the learner never sees. In
the learner's decisions those flights are left unfinished, the planner keeps the plan, and its
labels say "fly" for about half of the robot-decisions against a tenth in its own episodes.
``--finish-flights`` lets the planner fly the robots it has sent until they arrive, and the
learner drive the others.

``--head relocation`` trains a :class:`~agents.gnn.RelocationGNN` instead, acted on by a
:class:`~agents.gnn_policy.RelocationPolicy`: every ``--replan-period`` s the planner's
:meth:`~baselines.PlannerController.relocation_gains` of every robot and every centre of its
risk map's blocks (fly there alone, the rest greedy) are recorded at the state the team is in,
and the team's single best relocation (when it gains more than ``--threshold``) is the
teacher's decision, taken with probability β; the network is fitted to the gains.

Worlds: the randomized family with a team size drawn from ``--sizes`` (2–32), and a fraction
``--paper-fraction`` of episodes on the paper's scenario from random starts (seeds ≥ 100000, so
the benchmark's held-out starts 1000–1019 and the validation starts 2000–2019 are never seen).

Files in OUT: ``data/iter_<k>.npz`` (the recorded decisions), ``model.pt``/``.json`` (the latest
network and its card), ``best.pt``/``.json`` (the best on validation), and
``progress.json`` (per iteration: β, decisions, loss, validation score, wall time). Every file is
written atomically; ``--resume`` continues after the last finished iteration, with the arguments
it recorded (only ``--iterations``, ``--workers`` and ``--no-progress`` may change), bit-identical
to a run that was never interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tocc_env._io import atomic_write
from tocc_env.scenario import Scenario

# Paper starts for validation, disjoint from the benchmark's held-out starts (1000–1019) and
# from training (≥ 100000); the commands score the first 3 unless told more.
VALIDATION_STARTS = tuple(range(2000, 2020))
DEFAULT_VALIDATION_STARTS = 3
_TRAIN_SEED_BASE = 100_000
# training_world indices of the validation worlds: a stream no training run reaches.
VALIDATION_INDEX = 1_000_000
# imitate draws its validation worlds from one stream for every training seed, so that the seeds'
# models are scored on the same worlds; its episodes are the benchmark's 60 s.
VALIDATION_SEED = 0
_VALIDATION_HORIZON = 60.0
_TRAIN_SIDE = 100.0   # m: the side of every training world (the paper's and the randomized)


# Arguments that may change on --resume without changing the results.
FREE_ON_RESUME = ("out", "resume", "iterations", "workers", "no_progress", "command")
# What runs recorded before these options existed did.
_BEFORE_OPTION = {"inputs": "side", "finish_flights": False, "validation_worlds": 0,
                  "head": "action", "threshold": 0.01, "replan_period": 2.0, "label_robots": 8,
                  "teacher_future": "known", "risk_rate": False}


def restore_arguments(args: argparse.Namespace, recorded: dict[str, Any],
                      before_option: dict[str, Any] | None = None) -> None:
    """Put a resumed run's recorded arguments back on ``args``: all but :data:`FREE_ON_RESUME`.

    A resumed run continues the recorded one whatever else is passed again; an argument the run
    did not record takes its ``before_option`` value (what it did before the option existed).
    ``recorded["iterations"]`` becomes the new total, so that the cards record it.
    """
    for key, value in {**(before_option or {}), **recorded}.items():
        if key not in FREE_ON_RESUME:
            setattr(args, key, value)
    recorded["iterations"] = args.iterations


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--resume", action="store_true",
                   help="continue after the last iteration in OUT/progress.json, with the "
                   "arguments it recorded (only --iterations, --workers and --no-progress may "
                   "change)")
    p.add_argument("--iterations", type=int, default=6, help="DAgger iterations in all")
    p.add_argument("--episodes", type=int, default=10, help="episodes per iteration")
    p.add_argument("--sizes", type=int, nargs=2, default=[2, 32], metavar=("MIN", "MAX"),
                   help="team sizes of the randomized worlds (inclusive)")
    p.add_argument("--paper-fraction", type=float, default=0.25,
                   help="share of episodes on the paper's scenario (random starts)")
    p.add_argument("--horizon", type=float, default=60.0, help="s per training episode")
    p.add_argument("--action-repeat", type=int, default=5,
                   help="env steps per decision (5 × dt 0.01 s = every 0.05 s)")
    p.add_argument("--neighbors", type=int, default=6, help="K of the observation layout")
    p.add_argument("--risk-map", type=int, default=8, help="M of the M×M risk map entry")
    p.add_argument("--risk-rate", action="store_true",
                   help="observe the rate of change of each risk map block too (the "
                   "observation layout's risk_rate entry: where the risk mass is going)")
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--rounds", type=int, default=2, help="rounds of message passing")
    p.add_argument("--greedy-radius", type=float, default=1.0,
                   help="m: learn a correction of greedy with this slow-down radius (0: learn "
                   "the whole action)")
    # The choices are agents.gnn.INPUTS, spelled out so that the CLI starts without torch.
    p.add_argument("--inputs", choices=("side", "local"), default="side",
                   help="how the network reads lengths and shares: as fractions of the side and "
                   "of the team (side), or in each robot's local length (local), so that team "
                   "sizes beyond training look familiar")
    p.add_argument("--finish-flights", action="store_true",
                   help="in the learner's decisions, let the planner fly the robots it has sent "
                   "to a target until they reach it (the learner drives the others)")
    p.add_argument("--head", choices=("action", "relocation"), default="action",
                   help="what the network learns: the planner's action at every decision "
                   "(action), or the gain of relocating each robot to each block of its risk "
                   "map, acted on every --replan-period s (relocation)")
    p.add_argument("--threshold", type=float, default=0.01,
                   help="--head relocation: the least gain (a fraction of H_t) a robot leaves "
                   "greedy for, the teacher's and the shipped policy's")
    p.add_argument("--replan-period", type=float, default=2.0,
                   help="--head relocation: s between relocation decisions")
    p.add_argument("--label-robots", type=int, default=8,
                   help="--head relocation: robots the planner scores at each plan moment, "
                   "drawn at random in larger teams (each costs a simulated window per block)")
    p.add_argument("--teacher-future", choices=("known", "present"), default="known",
                   help="the density the planner scores its labels on: the known future, or the "
                   "present one frozen over its window (labels of what the learner can see)")
    p.add_argument("--epochs", type=int, default=4, help="passes over the data per iteration")
    p.add_argument("--batch", type=int, default=64, help="teams per gradient step")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the fitting")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--validation-starts", type=int, default=DEFAULT_VALIDATION_STARTS,
                   choices=range(len(VALIDATION_STARTS) + 1), metavar="K",
                   help=f"paper starts 2000, 2001, … to score each iteration on, 0–"
                   f"{len(VALIDATION_STARTS)} (0: none, and no best.pt without "
                   f"--validation-worlds; default {DEFAULT_VALIDATION_STARTS})")
    p.add_argument("--validation-worlds", type=int, default=0, metavar="W",
                   help="randomized worlds of the training family (--sizes robots, the same "
                   "worlds for every --seed) to score each iteration on as well; the score is "
                   "then the mean of the paper starts' and the worlds' × greedy (default 0)")
    p.add_argument("--workers", type=int, default=2, help="processes for the rollouts")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def refuse(command: str, problems: list[tuple[bool, str]]) -> None:
    """Exit with the first message whose condition holds, naming the command."""
    for bad, message in problems:
        if bad:
            raise SystemExit(f"tocc {command}: {message}")


def _check(args: argparse.Namespace) -> None:
    """Refuse arguments that cannot make a run, naming the argument."""
    refuse("imitate", [
        (args.iterations < 0, "--iterations must be ≥ 0"),
        (args.episodes < 1, "--episodes must be ≥ 1"),
        (not 1 <= args.sizes[0] <= args.sizes[1], "--sizes needs 1 ≤ MIN ≤ MAX"),
        (not 0.0 <= args.paper_fraction <= 1.0, "--paper-fraction must be in [0, 1]"),
        (not args.horizon > 0, "--horizon must be > 0"),
        (args.action_repeat < 1, "--action-repeat must be ≥ 1"),
        (args.epochs < 1, "--epochs must be ≥ 1"),
        (args.batch < 1, "--batch must be ≥ 1"),
        (args.threads < 1, "--threads must be ≥ 1"),
        (not args.lr > 0, "--lr must be > 0"),
        (args.validation_worlds < 0, "--validation-worlds must be ≥ 0"),
        (args.head == "relocation" and args.risk_map < 1,
         "--head relocation scores the blocks of the risk map: it needs --risk-map ≥ 1"),
        (args.head == "relocation" and args.finish_flights,
         "--finish-flights is for --head action (a relocation's flight is the learner's own)"),
        (args.head == "relocation" and not args.greedy_radius > 0,
         "--head relocation needs --greedy-radius > 0 (the radius at which a flight ends)"),
        (not (np.isfinite(args.threshold) and args.threshold >= 0), "--threshold must be ≥ 0"),
        (not args.replan_period > 0, "--replan-period must be > 0"),
        (args.label_robots < 1, "--label-robots must be ≥ 1"),
        (args.workers < 1, "--workers must be ≥ 1"),
    ])


@dataclass(frozen=True)
class Job:
    """One rollout: the world, its start, the learner's weights and the mixture β."""

    world: Scenario
    start: int
    beta: float
    weights: dict[str, Any] | None
    config: dict[str, Any]
    rng_seed: int


def training_world(index: int, seed: int, sizes: tuple[int, int], paper_fraction: float,
                   horizon: float) -> tuple[Scenario, int]:
    """The ``index``-th training world and its start seed (deterministic in ``seed``)."""
    from tocc_env.scenarios import paper, randomized
    rng = np.random.default_rng([seed, index])
    start = _TRAIN_SEED_BASE + 1000 * seed + index
    if rng.random() < paper_fraction:
        return paper(horizon=horizon), start
    n = int(rng.integers(sizes[0], sizes[1] + 1))
    return randomized(rng, n_robots=n, horizon=horizon), start


def _net(config: dict[str, Any], weights: dict[str, Any] | None):
    from agents.gnn import CoverageGNN, RelocationGNN
    from tocc_env.observation import ObservationLayout
    layout = ObservationLayout(n_neighbors=config["neighbors"], risk_map=config["risk_map"],
                               risk_rate=config.get("risk_rate", False))
    if config.get("head") == "relocation":
        net = RelocationGNN(layout, hidden=config["hidden"], rounds=config["rounds"],
                            inputs=config["inputs"])
    else:
        net = CoverageGNN(layout, hidden=config["hidden"], rounds=config["rounds"],
                          greedy_radius=config["greedy_radius"],
                          inputs=config.get("inputs", "side"))
    if weights is not None:
        net.load_state_dict(weights)
    return net


def _policy(config: dict[str, Any], net: Any, scenario: Scenario):
    """The learner's policy for ``net`` (of ``config``) in ``scenario``."""
    from agents.gnn_policy import GNNPolicy, RelocationPolicy
    if config.get("head") == "relocation":
        return RelocationPolicy(net, scenario, action_repeat=config["repeat"],
                                threshold=config["threshold"],
                                replan_period=config["replan_period"], radius=config["radius"])
    return GNNPolicy(net, scenario, action_repeat=config["repeat"])


def rollout(job: Job) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """One DAgger episode: (observation blocks, the planner's actions there), or with the
    relocation head (the blocks at the plan moments, the planner's relocation gains there)."""
    import torch
    if job.config.get("head") == "relocation":
        return _relocation_rollout(job)

    from agents.gnn_policy import GNNPolicy
    from agents.trained_policy import CentroidVelocity
    torch.set_num_threads(1)
    cfg = job.config
    env = env_for(job.world, cfg)
    expert = _teacher(cfg, env)
    learner = (GNNPolicy(_net(cfg, job.weights), env.scenario, action_repeat=cfg["repeat"])
               if job.weights is not None else None)
    # What the learner would see: the centroid velocity over its own period, not the env's step.
    seen = CentroidVelocity(env.layout, env.scenario, cfg["repeat"] * env.scenario.dt)
    rng = np.random.default_rng(job.rng_seed)
    obs, _ = env.reset(seed=job.start)
    expert.reset()
    if learner is not None:
        learner.reset()
    blocks, labels = [], []
    actions: dict[str, np.ndarray] = {}
    for step in range(env.scenario.max_steps):
        if step % cfg["repeat"] == 0:
            teacher = expert(obs)
            block = np.stack([obs[a] for a in env.agents])
            blocks.append(seen(block).astype(np.float32))
            labels.append(np.stack([teacher[a] for a in env.agents]).astype(np.float32))
            if learner is None or rng.random() < job.beta:
                actions = teacher
            else:
                mine = learner.act(block)
                if cfg.get("finish_flights"):
                    # The planner's flights are its hidden state (a target the learner cannot
                    # see): left to the learner, they are never finished and the plan stays.
                    for i in np.flatnonzero(expert.flying):
                        mine[i] = teacher[env.agents[i]]
                actions = {a: mine[i] for i, a in enumerate(env.agents)}
        obs, _, _, trunc, _ = env.step(actions)
        if not env.agents or all(trunc.values()):
            break
    return blocks, labels


def env_for(world: Scenario | str, config: dict[str, Any]) -> Any:
    """The ParallelEnv of ``world`` with the observation layout of the network ``config``."""
    from tocc_env.parallel_env import TOCCParallelEnv
    return TOCCParallelEnv(world, n_neighbors=config["neighbors"], risk_map=config["risk_map"],
                           risk_rate=config.get("risk_rate", False))


def _teacher(config: dict[str, Any], env: Any) -> Any:
    """The planner that labels an episode of ``env`` (its model's density per ``config``)."""
    from baselines import make_policy
    return make_policy("planner", env.scenario, layout=env.layout,
                       known_future=config.get("teacher_future", "known") == "known")


def _relocation_rollout(job: Job) -> tuple[list[np.ndarray], list[np.ndarray]]:
    import torch

    from agents.gnn_policy import RelocationPolicy
    from tocc_env.rollout import run_episode
    torch.set_num_threads(1)
    cfg = job.config
    env = env_for(job.world, cfg)
    teacher = _teacher(cfg, env)
    rng = np.random.default_rng(job.rng_seed)
    blocks: list[np.ndarray] = []
    labels: list[np.ndarray] = []

    class Taught(RelocationPolicy):
        """The learner, its states labelled by the planner, which decides with probability β."""

        def gains(self, block, sources, targets, positions, t):
            n = len(positions)
            scored = (None if n <= cfg["label_robots"] else
                      rng.choice(n, cfg["label_robots"], replace=False))
            taught = teacher.relocation_gains(positions, t, self._centres, scored)
            blocks.append(block.copy())
            labels.append(taught.astype(np.float32))
            if job.weights is None or rng.random() < job.beta:
                return taught, True
            return super().gains(block, sources, targets, positions, t)

    learner = Taught(_net(cfg, job.weights), env.scenario, action_repeat=cfg["repeat"],
                     threshold=cfg["threshold"], replan_period=cfg["replan_period"],
                     radius=cfg["radius"])
    run_episode(env, learner, seed=job.start)
    return blocks, labels


def _config(args: argparse.Namespace) -> dict[str, Any]:
    return {"neighbors": args.neighbors, "risk_map": args.risk_map,
            "risk_rate": args.risk_rate, "hidden": args.hidden,
            "rounds": args.rounds, "repeat": args.action_repeat, "inputs": args.inputs,
            "finish_flights": args.finish_flights, "head": args.head,
            "threshold": args.threshold, "replan_period": args.replan_period,
            "radius": args.greedy_radius, "label_robots": args.label_robots,
            "teacher_future": args.teacher_future,
            "greedy_radius": args.greedy_radius / _TRAIN_SIDE if args.greedy_radius > 0 else None}


class Decisions:
    """Every recorded decision: the teams' observation blocks, the planner's actions, and each
    block's neighbour graph, in flat arrays with per-block offsets."""

    def __init__(self) -> None:
        self.obs: list[np.ndarray] = []
        self.act: list[np.ndarray] = []
        self.edges: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, blocks: list[np.ndarray], labels: list[np.ndarray], layout: Any) -> None:
        from agents.gnn import neighbour_graph
        self.obs += blocks
        self.act += labels
        self.edges += [neighbour_graph(b, layout) for b in blocks]

    def __len__(self) -> int:
        return len(self.obs)

    def save(self, path: Path, first: int) -> None:
        """The decisions from index ``first`` on, as one ``.npz`` (atomically)."""
        part = slice(first, len(self))
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, obs=np.concatenate(self.obs[part]),
                                act=np.concatenate(self.act[part]),
                                sizes=np.array([len(b) for b in self.obs[part]]))

    def load(self, path: Path, layout: Any) -> None:
        with np.load(path) as f:
            cuts = np.cumsum(f["sizes"])[:-1]
            self.add(np.split(f["obs"], cuts), np.split(f["act"], cuts), layout)

    def batch(self, indices: np.ndarray) -> tuple[Any, Any, Any, Any]:
        """(observations, sources, targets, actions) tensors of the teams ``indices``."""
        import torch
        offsets = np.cumsum([0] + [len(self.obs[i]) for i in indices[:-1]])
        src = np.concatenate([self.edges[i][0] + o for i, o in zip(indices, offsets)])
        dst = np.concatenate([self.edges[i][1] + o for i, o in zip(indices, offsets)])
        return (torch.as_tensor(np.concatenate([self.obs[i] for i in indices])),
                torch.as_tensor(src), torch.as_tensor(dst),
                torch.as_tensor(np.concatenate([self.act[i] for i in indices])))


def fit(net: Any, data: Decisions, *, epochs: int, batch: int, lr: float, seed: int) -> float:
    """Regression of the network onto the recorded labels by its own ``loss`` (the planner's
    actions, or its relocation gains); the last epoch's mean loss."""
    import torch
    torch.manual_seed(seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    net.train()
    loss_sum = 0.0   # the last epoch's mean, 0 for an empty data set
    for _ in range(epochs):
        order = rng.permutation(len(data))
        loss_sum, count = 0.0, 0
        for k in range(0, len(order), batch):
            obs, src, dst, act = data.batch(order[k:k + batch])
            loss = net.loss(net(obs, src, dst), act)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += loss.item() * len(obs)
            count += len(obs)
        loss_sum /= max(count, 1)
    net.eval()
    return loss_sum


def episode_cost(world: Scenario | str, start: int, weights: dict[str, Any] | None,
                 config: dict[str, Any]) -> float:
    """Episode-mean H_t from ``start`` in ``world`` of greedy (``weights`` None) or of the network
    of ``config`` (see ``_config``) with these weights."""
    import torch

    from baselines import make_policy
    from tocc_env.rollout import run_episode
    torch.set_num_threads(1)
    env = env_for(world, config)
    policy = (make_policy("greedy", env.scenario, layout=env.layout) if weights is None else
              _policy(config, _net(config, weights), env.scenario))
    return run_episode(env, policy, seed=start).mean_time_cost


def cost_of(item: tuple[Scenario | str, int, dict[str, Any] | None, dict[str, Any]]) -> float:
    """:func:`episode_cost` of one ``(world, start, weights, config)`` job (for ``map``)."""
    return episode_cost(*item)


def validation_set(starts: int, worlds: int, *, seed: int, sizes: tuple[int, int],
                   horizon: float) -> list[tuple[Scenario | str, int]]:
    """The first ``starts`` paper validation starts, then ``worlds`` randomized worlds of the
    training family drawn from their own stream (indices no training run reaches, never a
    held-out seed ≥ 10000), all ``horizon`` s long."""
    from tocc_env.scenarios import paper
    return ([(paper(horizon=horizon), s) for s in VALIDATION_STARTS[:starts]]
            + [training_world(VALIDATION_INDEX + i, seed, sizes, 0.0, horizon)
               for i in range(worlds)])


def validation_ratios(scores: list[float], greedy: list[float], n_paper: int) -> dict[str, float]:
    """× greedy on the validation set: ``paper`` (Σ H̄_t / Σ greedy's over the paper starts),
    ``worlds`` (the mean of H̄_t / greedy's over the worlds, so that 2 and 32 robots weigh alike)
    and ``x_greedy``, the mean of the two (either one where the other set is empty)."""
    h, g = np.asarray(scores, float), np.asarray(greedy, float)
    parts = {}
    if n_paper:
        parts["paper"] = float(h[:n_paper].sum() / g[:n_paper].sum())
    if len(h) > n_paper:
        parts["worlds"] = float(np.mean(h[n_paper:] / g[n_paper:]))
    if parts:
        parts["x_greedy"] = float(np.mean(list(parts.values())))
    return parts


@contextlib.contextmanager
def parallel_map(workers: int) -> Iterator[Callable[..., Iterator[Any]]]:
    """A ``map`` over ``workers`` spawned processes (the builtin ``map`` for one or fewer)."""
    if workers <= 1:
        yield map
        return
    from agents.benchmark_run import init_worker
    # spawn, not fork: numba's and torch's thread pools are not fork-safe.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=init_worker) as pool:
        yield pool.map


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from agents.gnn_policy import read_gnn, save_gnn
    out: Path = args.out
    progress_path = out / "progress.json"
    if args.resume:
        if not progress_path.is_file():
            raise SystemExit(f"--resume: {progress_path} does not exist")
        progress = json.loads(progress_path.read_text())
        restore_arguments(args, progress["arguments"], _BEFORE_OPTION)
    else:
        if progress_path.exists():
            raise SystemExit(f"{out} holds a run already: pass --resume, or another --out")
        progress = {"arguments": {k: (str(v) if isinstance(v, Path) else v)
                                  for k, v in vars(args).items() if k != "func"},
                    "iterations": [], "greedy": None}
    _check(args)
    cfg = _config(args)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    net = _net(cfg, None)
    data = Decisions()
    done = len(progress["iterations"])
    if done:
        net, _ = read_gnn(out / "model.pt")
        for k in range(done):
            data.load(out / "data" / f"iter_{k}.npz", net.layout)
    (out / "data").mkdir(parents=True, exist_ok=True)
    start_wall = time.perf_counter() - sum(it["wall_s"] for it in progress["iterations"])
    bar = tqdm(total=args.iterations * args.episodes, initial=done * args.episodes,
               desc="imitate", unit="episode", disable=args.no_progress)
    with parallel_map(args.workers) as each:
        validation = validation_set(args.validation_starts, args.validation_worlds,
                                    seed=VALIDATION_SEED, sizes=tuple(args.sizes),
                                    horizon=_VALIDATION_HORIZON)
        if progress["greedy"] is None:
            progress["greedy"] = list(each(cost_of, [(w, s, None, cfg) for w, s in validation]))
        for k in range(done, args.iterations):
            t0 = time.perf_counter()
            beta = 0.5 ** k
            weights = None if k == 0 else {n: t.clone() for n, t in net.state_dict().items()}
            jobs = []
            for e in range(args.episodes):
                index = k * args.episodes + e
                world, start = training_world(index, args.seed, tuple(args.sizes),
                                              args.paper_fraction, args.horizon)
                jobs.append(Job(world, start, beta, weights, cfg, rng_seed=index))
            first = len(data)
            for blocks, labels in each(rollout, jobs):
                data.add(blocks, labels, net.layout)
                bar.update()
            data.save(out / "data" / f"iter_{k}.npz", first)
            if k == 0:
                net.standardize_with(np.concatenate(data.obs))
            loss = fit(net, data, epochs=args.epochs, batch=args.batch, lr=args.lr,
                       seed=args.seed + k)
            weights = {n: t.clone() for n, t in net.state_dict().items()}
            scores = list(each(cost_of, [(w, s, weights, cfg) for w, s in validation]))
            ratios = validation_ratios(scores, progress["greedy"], args.validation_starts)
            ratio = ratios.get("x_greedy")
            record = {"iteration": k, "beta": beta, "decisions": len(data),
                      "loss": loss, "validation": scores, "x_greedy": ratio,
                      "wall_s": time.perf_counter() - t0}
            if args.validation_worlds:
                record |= {"x_greedy_paper": ratios.get("paper"),
                           "x_greedy_worlds": ratios["worlds"]}
            card = {"training": {"recipe": "DAgger from the planner", "iterations": k + 1,
                                 "arguments": progress["arguments"],
                                 "validation_x_greedy": ratio}}
            if args.head == "relocation":
                card |= {"threshold": args.threshold, "replan_period": args.replan_period,
                         "radius": args.greedy_radius}
            save_gnn(net, out / "model.pt", action_repeat=cfg["repeat"], extra=card)
            best = min([it["x_greedy"] for it in progress["iterations"]
                        if it["x_greedy"] is not None] + [np.inf])
            if ratio is not None and ratio < best:
                save_gnn(net, out / "best.pt", action_repeat=cfg["repeat"], extra=card)
            progress["iterations"].append(record)
            with atomic_write(progress_path) as fh:
                fh.write(json.dumps(progress, indent=1) + "\n")
            tqdm.write(f"iteration {k}: beta {beta:.3f}, {len(data)} decisions, loss {loss:.4f}, "
                       f"validation {ratio if ratio is None else round(ratio, 4)}x greedy, "
                       f"{record['wall_s']:.0f} s, "
                       f"{time.perf_counter() - start_wall:.0f} s in all")
    bar.close()
    return 0
