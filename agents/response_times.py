"""Response-time distributions per policy on one scenario with accidents (phase 2).

:func:`response_time_study` runs every policy from the same start seeds with the accident process
on, and writes to ``OUT``: ``response_times.png`` (histogram and box plot per policy),
``response_times.json`` (every response time, and the summaries) and ``response_times.md`` (the
table). ``python -m agents.response_times`` runs it on the paper's scenario for the baselines,
plus a shipped agent with ``--agent NAME``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import tocc_env
from tocc_env.incidents import summarize
from tocc_env.policy import Policy
from tocc_env.rollout import run_episode
from tocc_env.scenario import Scenario
from tocc_env.scenarios import paper

DEFAULT_POLICIES = ("lloyd", "fixed_time", "greedy")
DEFAULT_RATE = 0.2
DEFAULT_EPISODES = 5
DEFAULT_OUT = "results/response_times"


@dataclass(frozen=True)
class PolicyResponses:
    """What one policy's episodes gave.

    ``times``: response times (s) of every accident reached, over all episodes; ``summary``:
    :func:`~tocc_env.incidents.summarize` of all their accidents; ``rms``: sqrt(mean T²) of
    ``times``; ``rms_analytic``: the episodes' mean of sqrt(mean H_t / mean M), the RMS that
    phase 1 optimizes (H_t of the robots covering at each step).
    """

    name: str
    times: np.ndarray
    summary: dict[str, float | int]
    rms: float
    rms_analytic: float


def default_policies(scenario: Scenario, names: Sequence[str] = DEFAULT_POLICIES,
                     agent: str | None = None) -> dict[str, Policy]:
    """The baselines ``names`` (``baselines.make_policy``), plus the shipped agent ``agent``."""
    from baselines import make_policy

    policies = {name: make_policy(name, scenario) for name in names}
    if agent is not None:
        from agents.policies import load_policy
        policies[agent] = load_policy(agent, scenario)
    return policies


def collect(policies: Mapping[str, Policy], scenario: Scenario, *,
            episodes: int = DEFAULT_EPISODES, seed: int = 0) -> dict[str, PolicyResponses]:
    """Run each policy for ``episodes`` episodes from start seeds ``seed``, ``seed + 1`` …"""
    if scenario.accident_rate <= 0:
        raise ValueError("a response-time study needs accidents: give the scenario an "
                         f"accident_rate > 0 (1/s), got {scenario.accident_rate}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if not policies:
        raise ValueError("policies is empty: give at least one {name: policy}")
    env = tocc_env.parallel_env(scenario)
    results = {}
    for name, policy in policies.items():
        log, rms_analytic = [], []
        for k in range(episodes):
            episode = run_episode(env, policy, seed=seed + k)
            log += episode.accident_log
            rms_analytic.append(episode.rms_response_time)
        times = np.array([a.response_time for a in log if a.resolved], dtype=float)
        rms = float(np.sqrt(np.mean(times ** 2))) if times.size else math.nan
        results[name] = PolicyResponses(name, times, summarize(log), rms,
                                        float(np.mean(rms_analytic)))
    return results


def plot(results: Mapping[str, PolicyResponses], path: str | Path, *, title: str = "") -> None:
    """Histograms (left) and box plots (right, whiskers 5–95 %, mean as a dot) per policy."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.2), dpi=110, layout="constrained")
    hist, box = fig.subplots(1, 2, width_ratios=(3, 2))
    reached = {name: r.times for name, r in results.items() if r.times.size}
    if reached:
        top = max(t.max() for t in reached.values())
        bins = np.linspace(0.0, top * 1.02, 31)
        for name, times in reached.items():
            hist.hist(times, bins=bins, density=True, histtype="step", linewidth=1.6,
                      label=f"{name} (n={times.size})")
        hist.legend(frameon=False)
        box.boxplot(list(reached.values()), tick_labels=list(reached), whis=(5, 95),
                    showmeans=True, meanprops={"marker": "o", "markerfacecolor": "black",
                                               "markeredgecolor": "black", "markersize": 4})
    hist.set(xlabel="response time (s)", ylabel="density",
             title="response-time distribution")
    box.set(ylabel="response time (s)", title="box: quartiles, whiskers 5–95 %, dot: mean")
    if title:
        fig.suptitle(title)
    fig.savefig(path)


def _finite(x: float) -> float | None:
    return None if isinstance(x, float) and not math.isfinite(x) else x


def markdown_table(results: Mapping[str, PolicyResponses]) -> str:
    """One row per policy: accidents, reached, mean, p95, worst, RMS, analytic RMS (s)."""
    def fmt(x: float) -> str:
        return "–" if not math.isfinite(x) else f"{x:.2f}"

    header = ("| policy | accidents | reached | mean (s) | p95 (s) | worst (s) | RMS (s) "
              "| sqrt(H_t/M) (s) |")
    lines = [header, "|---" * 8 + "|"]
    for name, r in results.items():
        s = r.summary
        lines.append(f"| {name} | {s['count']} | {s['resolved']} | {fmt(s['mean'])} | "
                     f"{fmt(s['p95'])} | {fmt(s['worst'])} | {fmt(r.rms)} | "
                     f"{fmt(r.rms_analytic)} |")
    return "\n".join(lines) + "\n"


def response_time_study(policies: Mapping[str, Policy], scenario: Scenario, out: str | Path, *,
                        episodes: int = DEFAULT_EPISODES, seed: int = 0
                        ) -> dict[str, PolicyResponses]:
    """:func:`collect`, then write the figure, the JSON and the Markdown table into ``out``."""
    results = collect(policies, scenario, episodes=episodes, seed=seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = (f"{scenario.name}: {scenario.accident_rate:g} accidents/s, dwell "
             f"{scenario.dwell_time:g} s, {episodes} episodes of {scenario.horizon:g} s")
    plot(results, out / "response_times.png", title=label)
    body: dict[str, Any] = {
        "scenario": scenario.to_dict(), "episodes": episodes,
        "seeds": list(range(seed, seed + episodes)),
        "policies": {name: {**{k: _finite(v) for k, v in r.summary.items()},
                            "rms": _finite(r.rms), "rms_analytic": _finite(r.rms_analytic),
                            "response_times": r.times.tolist()}
                     for name, r in results.items()},
    }
    (out / "response_times.json").write_text(json.dumps(body, indent=1) + "\n")
    notes = ("Response time: from an accident's occurrence to its robot's arrival, over every "
             "accident reached (open ones at the horizon are counted in *accidents* only). "
             "RMS: sqrt(mean T²) of those; sqrt(H_t/M): the analytic RMS of the covering team, "
             "averaged over the episodes.")
    (out / "response_times.md").write_text(
        f"# Response times\n\n{label}.\n\n{markdown_table(results)}\n{notes}\n")
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agents.response_times",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--policies", default=",".join(DEFAULT_POLICIES),
                        help="comma-separated baseline names (default: %(default)s)")
    parser.add_argument("--agent", default=None, help="a shipped agent's name to add")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE,
                        help="accident rate, 1/s (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES)
    parser.add_argument("--seed", type=int, default=0, help="first start seed")
    parser.add_argument("--out", default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    args = parser.parse_args(argv)
    scenario = paper(accident_rate=args.rate)
    names = [n for n in args.policies.split(",") if n]
    results = response_time_study(default_policies(scenario, names, args.agent), scenario,
                                  args.out, episodes=args.episodes, seed=args.seed)
    print(markdown_table(results), end="")
    print(f"wrote {Path(args.out) / 'response_times.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
