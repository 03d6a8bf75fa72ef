"""The barrier safety filter: its cost against a plain env step, and collisions with and without it.

Speed: ``BarrierFilter.filter`` at N = 4, 32, 64 robots of radius 1 m, top speeds 8–12 m/s, period
0.01 s, spread uniformly over the paper's 100 m square (no two overlapping) and commanded at top
speed towards random goals, against ``tocc_env.parallel_env("paper", speeds=[10.0]*N)``'s
``step`` timed in the same run (these machines are shared: only same-run ratios carry). The
filter runs over a cycle of 400 such worlds, each with a fresh drift, so its time is the mean over
steps with and without conflicts; the table also gives the active pairs and solver calls per step.

Collisions: whole runs of greedy go-to-goal (a new random goal on arrival, the stress a coverage
controller never applies: it spreads robots apart), integrated exactly with the scenario's drift
and the walls, on the paper's scenario (4 robots, 8–12 m/s) and on randomized worlds of 32 robots,
as single integrators and as unicycles (``tocc_env.unicycle``: lookahead ℓ = 0.5 m, the
scenario's turn rate), each with the filter and without it, counting colliding pairs every step.

    python benchmarks/bench_safety.py [--seconds 0.5] [--repeats 5] [--runs 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from _harness import timed_interleaved

import tocc_env
from tocc_env import safety, scenarios, unicycle
from tocc_env.dynamics import move
from tocc_env.safety import BarrierFilter, separation

RADIUS = 1.0
SIDE = 100.0
DT = 0.01


def spread(rng: np.random.Generator, n: int, side: float = SIDE, radius: float = RADIUS
           ) -> np.ndarray:
    """n robots uniform in the square, redrawn until no two overlap (with 1 cm to spare)."""
    pts = np.empty((0, 2))
    while len(pts) < n:
        p = rng.uniform(radius, side - radius, 2)
        if not len(pts) or (np.linalg.norm(pts - p, axis=1) >= 2 * radius + 0.01).all():
            pts = np.vstack((pts, p))
    return pts


def towards(pos: np.ndarray, goals: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    to = goals - pos
    dist = np.linalg.norm(to, axis=1, keepdims=True)
    return to / np.maximum(dist, 1e-12) * np.minimum(speeds[:, None], dist / DT)


class Counted:
    """Counts the solver calls the filter makes (qpsolvers.solve_problem, as the module calls it)."""

    def __init__(self) -> None:
        self.calls = 0
        self._solve = safety.qpsolvers.solve_problem

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self._solve(*args, **kwargs)


def filter_cycle(n: int, seed: int, worlds: int = 400):
    """A closure that filters the next of ``worlds`` spread worlds per call, and the worlds."""
    rng = np.random.default_rng(seed)
    speeds = rng.uniform(8.0, 12.0, n)
    f = BarrierFilter(speeds, RADIUS, DT, side=SIDE)
    sc = scenarios.paper()
    cases = []
    for k in range(worlds):
        pos = spread(rng, n)
        u = towards(pos, rng.uniform(0, SIDE, (n, 2)), speeds)
        cases.append((pos, u, sc.disturbance_displacement(k * 0.37, DT)))
    state = {"k": 0}

    def step() -> None:
        pos, u, drift = cases[state["k"]]
        state["k"] = (state["k"] + 1) % worlds
        f.filter(pos, u, drift=drift)
    return step, f, cases


def env_step(n: int):
    env = tocc_env.parallel_env("paper", speeds=[10.0] * n)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.possible_agents}

    def step() -> None:
        if not env.agents:
            env.reset()
        env.step(actions)
    return step


def coverage_steps(n: int, dynamics: str, steps: int, rounds: int) -> dict[str, float]:
    """Median seconds per ``ParallelEnv.step`` of greedy coverage in the randomized world 10000
    with n robots of radius 1 m, for ``safety="none"`` and ``"barrier"``: the two envs step in
    turn, ``steps`` steps a round, and only ``env.step`` is timed (the greedy actions are
    computed outside it), so a change of the machine's load falls on both alike."""
    import statistics
    import time

    from baselines import GreedyCentroidController
    envs, policies, obs, samples = {}, {}, {}, {}
    for mode in ("none", "barrier"):
        sc = scenarios.randomized(10_000, n_robots=n, robot_radius=RADIUS, safety=mode,
                                  dynamics=dynamics)
        envs[mode], policies[mode] = tocc_env.parallel_env(sc), GreedyCentroidController(sc)
        obs[mode] = envs[mode].reset(seed=0)[0]
        samples[mode] = []
    for _ in range(rounds):
        for mode, env in envs.items():
            spent = 0.0
            for _ in range(steps):
                if not env.agents:
                    obs[mode] = env.reset()[0]
                actions = policies[mode](obs[mode])
                t0 = time.perf_counter()
                obs[mode] = env.step(actions)[0]
                spent += time.perf_counter() - t0
            samples[mode].append(spent / steps)
    team = envs["barrier"].sim.team
    return {"none": statistics.median(samples["none"]),
            "barrier": statistics.median(samples["barrier"]),
            "filtered": team.filtered_steps / max(1, envs["barrier"].sim.steps),
            "unsolved": team.unsolved_steps}


def conflict_counts(f: BarrierFilter, cases) -> tuple[float, float, float, float]:
    """Mean active pairs, share of steps with any, mean solver calls per step, unsolved steps."""
    counted = Counted()
    safety.qpsolvers.solve_problem = counted
    try:
        results = [f.filter(pos, u, drift=d) for pos, u, d in cases]
    finally:
        safety.qpsolvers.solve_problem = counted._solve
    active = np.array([r.active_pairs for r in results])
    return (float(active.mean()), float((active > 0).mean()), counted.calls / len(cases),
            float(sum(not r.solved for r in results)))


def run_world(sc, speeds: np.ndarray, seed: int, steps: int, use_filter: bool
              ) -> tuple[int, int, float, int, float]:
    """Greedy go-to-goal run: (colliding pair-steps, steps with a collision, min clearance,
    unsolved steps, mean active pairs)."""
    rng = np.random.default_rng(seed)
    n = len(speeds)
    pos = spread(rng, n, sc.side)
    goals = rng.uniform(0, sc.side, (n, 2))
    f = BarrierFilter(speeds, RADIUS, sc.dt, side=sc.side)
    pair_steps = bad_steps = unsolved = active = 0
    worst = math.inf
    for k in range(steps):
        arrived = np.linalg.norm(goals - pos, axis=1) < 0.5
        goals[arrived] = rng.uniform(0, sc.side, (int(arrived.sum()), 2))
        u = towards(pos, goals, speeds)
        drift = sc.disturbance_displacement(k * sc.dt, sc.dt)
        if use_filter:
            res = f.filter(pos, u, drift=drift)
            u = res.u
            unsolved += not res.solved
            active += res.active_pairs
        pos = move(pos, u, sc.dt, drift, sc.side)
        count, gap = separation(pos, RADIUS, cap=sc.side * math.sqrt(2))
        pair_steps += count
        bad_steps += count > 0
        worst = min(worst, gap)
    return pair_steps, bad_steps, worst, unsolved, active / steps


def run_unicycles(sc, speeds: np.ndarray, seed: int, steps: int, use_filter: bool
                  ) -> tuple[int, int, float, int, float]:
    """:func:`run_world` for unicycles (the project's exact arcs, `tocc_env.unicycle`): the
    lookahead points go greedily to their goals, through the filter or not."""
    rng = np.random.default_rng(seed)
    n, ell, turn = len(speeds), unicycle.DEFAULT_LOOKAHEAD, sc.max_turn_rate
    th = rng.uniform(-np.pi, np.pi, n)
    # The filter keeps the lookahead points r_i + r_j + 2ℓ apart: start them so, axles inside Q.
    tips = spread(rng, n, sc.side - 2 * ell, RADIUS + ell) + ell
    pos = tips - ell * np.stack((np.cos(th), np.sin(th)), axis=1)
    goals = rng.uniform(0, sc.side, (n, 2))
    f = BarrierFilter(speeds, RADIUS, sc.dt, side=sc.side, lookahead=ell, max_turn_rate=turn)
    pair_steps = bad_steps = unsolved = active = 0
    worst = math.inf
    for k in range(steps):
        tips = unicycle.lookahead_points(pos, th, ell)
        arrived = np.linalg.norm(goals - tips, axis=1) < 0.5
        goals[arrived] = rng.uniform(0, sc.side, (int(arrived.sum()), 2))
        u = towards(tips, goals, speeds)
        drift = sc.disturbance_displacement(k * sc.dt, sc.dt)
        if use_filter:
            res = f.filter(pos, u, drift=drift, headings=th)
            u = res.u
            unsolved += not res.solved
            active += res.active_pairs
        actions = unicycle.unicycle_actions(u, th, speeds, turn, ell)
        _, pos, th = unicycle.advance_unicycle(actions, speeds, turn, True, pos, th, sc.dt,
                                               drift, sc.side)
        count, gap = separation(pos, RADIUS, cap=sc.side * math.sqrt(2))
        pair_steps += count
        bad_steps += count > 0
        worst = min(worst, gap)
    return pair_steps, bad_steps, worst, unsolved, active / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5, help="duration of each timing sample")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--runs", type=int, default=3, help="collision runs per world kind")
    ap.add_argument("--steps", type=int, default=3000, help="steps per collision run (0.01 s)")
    ap.add_argument("--out", default="docs/figures/safety_speed.md",
                    help="the Markdown tables are written here")
    args = ap.parse_args()

    lines = [(f"Filter vs `parallel_env('paper', speeds=[10.0]*N).step`, same run; medians of "
              f"{args.repeats} runs of ~{args.seconds} s, taken in turn. Worlds: radius "
              f"{RADIUS} m, 8–12 m/s, Δ = {DT} s, spread uniformly over a {SIDE:.0f} m square, "
              f"top speed to random goals; the filter cycles over 400 of them."), "",
             ("| N | env step | filter | (filter + step) / step | active pairs / step | "
              "steps with any | solver calls / step | unsolved |"),
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in (4, 32, 64):
        filt, f, cases = filter_cycle(n, seed=n)
        times = timed_interleaved({"env": env_step(n), "filter": filt}, args.seconds,
                                  args.repeats)
        env_s, filter_s = times["env"][0], times["filter"][0]
        active, share, calls, unsolved = conflict_counts(f, cases)
        lines.append(f"| {n} | {env_s * 1e6:.0f} µs | {filter_s * 1e6:.1f} µs | "
                     f"{(filter_s + env_s) / env_s:.3f} | {active:.2f} | {share:.1%} | "
                     f"{calls:.3f} | {unsolved:.0f} |")
        print(lines[-1], flush=True)

    lines += ["", ("In the env: `ParallelEnv.step` alone (greedy coverage actions computed "
                   "outside the timed call) in the held-out randomized world 10000 with N robots "
                   f"of radius {RADIUS} m, `safety='barrier'` against `safety='none'`, stepped in "
                   "turn in one run; medians of the rounds."), "",
              "| N | dynamics | step, none | step, barrier | ratio | steps filtered | unsolved |",
              "|---:|---|---:|---:|---:|---:|---:|"]
    for n, dynamics in ((4, "single_integrator"), (64, "single_integrator"), (64, "unicycle")):
        got = coverage_steps(n, dynamics, steps=200, rounds=max(3, args.repeats))
        lines.append(f"| {n} | {dynamics} | {got['none'] * 1e6:.0f} µs | "
                     f"{got['barrier'] * 1e6:.0f} µs | {got['barrier'] / got['none']:.2f} | "
                     f"{got['filtered']:.1%} | {got['unsolved']} |")
        print(lines[-1], flush=True)

    lines += ["", (f"Collisions over {args.runs} runs of {args.steps} steps "
                   f"({args.steps * DT:.0f} s) each: greedy go-to-goal (new random goal on "
                   f"arrival), the scenario's drift, walls; radius {RADIUS} m; min clearance is "
                   f"‖p_i − p_j‖ − 2r of the axles."), "",
              ("| world | filter | colliding pair-steps | steps with a collision | "
               "min clearance (m) | unsolved steps | active pairs / step |"),
              "|---|---|---:|---:|---:|---:|---:|"]
    worlds = [("paper (4 robots, 8–12 m/s)", lambda s: scenarios.paper(), run_world),
              ("randomized, 32 robots", lambda s: scenarios.randomized(1000 + s, n_robots=32),
               run_world),
              ("paper, unicycles", lambda s: scenarios.paper(), run_unicycles),
              ("randomized, 32 unicycles",
               lambda s: scenarios.randomized(1000 + s, n_robots=32), run_unicycles)]
    for name, make, runner in worlds:
        for use in (False, True):
            total = np.zeros(2)
            worst, unsolved, active = math.inf, 0, 0.0
            for s in range(args.runs):
                sc = make(s)
                pair_steps, bad_steps, w, u, a = runner(sc, sc.speeds_array, s, args.steps, use)
                total += (pair_steps, bad_steps)
                worst, unsolved, active = min(worst, w), unsolved + u, active + a / args.runs
            extra = f"{unsolved} | {active:.3f}" if use else "– | –"
            lines.append(f"| {name} | {'barrier' if use else 'none'} | {total[0]:.0f} | "
                         f"{total[1]:.0f} | {worst:.4f} | {extra} |")
            print(lines[-1], flush=True)
    table = "\n".join(lines)
    print()
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table + "\n")


if __name__ == "__main__":
    main()
