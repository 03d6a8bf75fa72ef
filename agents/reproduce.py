"""``tocc reproduce``: the paper's Section 5 — fixed-time (both modes) against Lloyd, figures, claims.

Runs the paper's scenario (dt = 0.01 s, 60 s) for the fixed-time controller in ``paper`` mode
(unsaturated, on ``paper(saturate=False)``) and ``robust`` mode (‖u_i‖ ≤ v_i), and for Lloyd with
k = 0.4 (saturated), from the same random starts (env seeds ``--seed``, ``--seed`` + 1, …), and
writes into ``--out``:

- ``fig3a-d_paper.png``, ``fig3a-d_robust.png``: s_x, s_y, e_x, e_y of every robot over time
  (the first start), the analogues of Fig. 3a–d;
- ``fig3ef_time_cost.png``: H_t over time for the three controllers (first start) and fixed-time's
  H_t relative to Lloyd's for every start (Fig. 3e–f);
- ``fig4_snapshots.png`` and ``coverage.gif``: the coverage of the first start in robust mode
  (Fig. 4);
- ``input_norm.png``: ‖u_i‖ / v_i over time in both modes (what the paper's claims cost);
- ``claims.md`` and ``claims.json``: per start and controller, the settling times of s and e,
  H_t at the end, the ratio to Lloyd, the peak input, and which of the paper's claims held.

Settling times: "reach" is the first time a quantity drops below its threshold, "settle" the time
after which it stays below until the end. The centroid can jump when a local optimum of H_t
disappears as the density moves, so e may reach 0.1 m and later leave it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines import fixed_time_bounds, make_policy
from tocc_env.parallel_env import TOCCParallelEnv
from tocc_env.policy import Policy
from tocc_env.rendering import speed_colors, write_gif
from tocc_env.rollout import Episode, run_episode
from tocc_env.scenario import Scenario
from tocc_env.scenarios import paper

# policy name → (label, whether its scenario saturates the input)
CONTROLLERS = {
    "fixed_time_paper": ("fixed-time, paper mode (unsaturated)", False),
    "fixed_time": ("fixed-time, robust mode (‖u‖ ≤ v)", True),
    "lloyd": ("Lloyd, k = 0.4 (‖u‖ ≤ v)", True),
}
FIXED_TIME = ("fixed_time_paper", "fixed_time")
S_THRESHOLD = 0.05        # m, "s has settled"
E_THRESHOLDS = (0.5, 0.1)  # m, "e has settled"
CLAIM_S_TIME, CLAIM_E_TIME = 20.0, 30.0  # s, the paper's claims
MAX_RATIO = 1.05          # the worst a single start may lose to Lloyd (different local optima)
SNAPSHOT_TIMES = (0.0, 2.0, 5.0, 10.0, 30.0, 60.0)
GIF_PERIOD, GIF_SIZE, GIF_FPS = 1.0, 320, 8  # s between frames, pixels, frames/s: < 2 MB


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--starts", type=int, default=6, help="random starts (default 6)")
    parser.add_argument("--seed", type=int, default=0,
                        help="env seed of the first start; start i uses seed + i (default 0)")
    parser.add_argument("--out", type=Path, default=Path("reproduction"),
                        help="output folder (default ./reproduction)")
    parser.add_argument("--horizon", type=float, default=None,
                        help="episode length in s (default the paper's 60 s; shorter for a quick "
                             "look, the claims at 20 s and 30 s then read n/a)")


# ---- one run ------------------------------------------------------------------------------------
class _Traced:
    """A policy wrapper that keeps every action it sends and, if the policy has one, its s."""

    def __init__(self, policy: Policy):
        self.policy = policy
        self.name = policy.name
        self.control_period = policy.control_period

    def reset(self) -> None:
        self.policy.reset()
        self.actions: list[np.ndarray] = []
        self.sliding: list[np.ndarray] = []

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        actions = self.policy(observations)
        self.actions.append(np.stack(list(actions.values())))
        if hasattr(self.policy, "last_s"):
            self.sliding.append(self.policy.last_s.copy())
        return actions


@dataclass
class Run:
    """One controller from one start: the episode, e (T+1, N, 2), s (T, N, 2) or None, u (T, N, 2)."""

    controller: str
    seed: int
    speeds: np.ndarray
    episode: Episode
    e: np.ndarray
    s: np.ndarray | None
    u: np.ndarray


def run_one(controller: str, scenario: Scenario, seed: int, frame_every: int = 0) -> Run:
    env = TOCCParallelEnv(scenario)
    traced = _Traced(make_policy(controller, scenario))
    episode = run_episode(env, traced, seed=seed, frame_every=frame_every, frame_size=GIF_SIZE)
    u = np.array(traced.actions, dtype=float) * scenario.speeds_array[None, :, None]
    s = np.array(traced.sliding) if traced.sliding else None
    return Run(controller, seed, scenario.speeds_array, episode,
               episode.positions - episode.centroids, s, u)


# ---- metrics ------------------------------------------------------------------------------------
def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt((x * x).sum(-1))


def reach_time(times: np.ndarray, value: np.ndarray, threshold: float) -> float | None:
    """First time ``value`` < ``threshold``; ``None`` if never."""
    below = np.flatnonzero(value < threshold)
    return float(times[below[0]]) if below.size else None


def settle_time(times: np.ndarray, value: np.ndarray, threshold: float) -> float | None:
    """Time after which ``value`` stays below ``threshold`` to the end; ``None`` if it ends above."""
    above = np.flatnonzero(value >= threshold)
    if not above.size:
        return float(times[0])
    return None if above[-1] == len(value) - 1 else float(times[above[-1] + 1])


def _at(times: np.ndarray, value: np.ndarray, t: float) -> float | None:
    if t > times[-1] + 1e-9:
        return None
    return float(value[int(np.argmin(np.abs(times - t)))])


def run_metrics(start: int, run: Run, lloyd: Run, horizon: float) -> dict[str, Any]:
    """The claims-table row of ``run`` (Lloyd's run from the same start is the reference)."""
    times = run.episode.times
    e_max = _norm(run.e).max(-1)
    u_norm = _norm(run.u)
    h_end, h_lloyd = run.episode.final_time_cost, lloyd.episode.final_time_cost
    row: dict[str, Any] = {
        "start": start, "seed": run.seed, "controller": run.controller,
        "s_settle": (None if run.s is None
                     else settle_time(times[:-1], _norm(run.s).max(-1), S_THRESHOLD)),
    }
    for thr in E_THRESHOLDS:
        row[f"e{thr}_reach"] = reach_time(times, e_max, thr)
        row[f"e{thr}_settle"] = settle_time(times, e_max, thr)
    row.update({
        "e_at_30s": _at(times, e_max, CLAIM_E_TIME),
        # The jumps after convergence, when a local optimum of H_t vanishes as ψ moves.
        "e_max_after_30s": (float(e_max[times >= CLAIM_E_TIME].max())
                            if times[-1] >= CLAIM_E_TIME else None),
        "H_end": h_end,
        "H_ratio_lloyd": h_end / h_lloyd,
        # Same robots at the end within a few metres: the same local optimum as Lloyd's.
        "dp_lloyd": float(_norm(run.episode.positions[-1] - lloyd.episode.positions[-1]).max()),
        "peak_u": float(u_norm.max()),
        "peak_u_over_v": float((u_norm / run.speeds).max()),
    })
    if run.controller in FIXED_TIME:
        row["claim_s_20s"] = (None if horizon < CLAIM_S_TIME
                              else row["s_settle"] is not None and row["s_settle"] <= CLAIM_S_TIME)
        reached = row["e0.1_reach"]
        if reached is not None and reached <= CLAIM_E_TIME:
            row["claim_e_30s"] = True
        else:
            row["claim_e_30s"] = False if horizon >= CLAIM_E_TIME else None
        row["claim_below_lloyd"] = h_end < h_lloyd
    return row


def _all(values: list[bool | None]) -> bool | None:
    known = [v for v in values if v is not None]
    return all(known) if len(known) == len(values) else None


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The issue's acceptance checks over all starts (``None`` where the horizon is too short)."""
    by = {c: [r for r in rows if r["controller"] == c] for c in CONTROLLERS}
    h = {c: float(sum(r["H_end"] for r in rs)) for c, rs in by.items()}
    robust, paper_rows = by["fixed_time"], by["fixed_time_paper"]
    e30 = [r["e_at_30s"] for r in robust]
    has_e30 = all(v is not None for v in e30)
    ratios = [r["H_ratio_lloyd"] for r in robust]
    return {
        "starts": len(robust),
        "H_end_sum": h,
        "H_end_mean": {c: v / len(robust) for c, v in h.items()},
        "paper_s_within_20s_all_starts": _all([r["claim_s_20s"] for r in paper_rows]),
        "paper_e_within_30s_all_starts": _all([r["claim_e_30s"] for r in paper_rows]),
        "paper_peak_u": max(r["peak_u"] for r in paper_rows),
        "robust_peak_u_over_v": max(r["peak_u_over_v"] for r in robust),
        "robust_u_within_v": max(r["peak_u_over_v"] for r in robust) <= 1.0 + 1e-6,
        "robust_median_e_at_30s": float(np.median(e30)) if has_e30 else None,
        "robust_max_e_at_30s": max(e30) if has_e30 else None,
        "robust_median_e_at_30s_below_0.5": float(np.median(e30)) < 0.5 if has_e30 else None,
        "robust_every_e_at_30s_below_1": max(e30) < 1.0 if has_e30 else None,
        "robust_H_sum_below_lloyd": h["fixed_time"] < h["lloyd"],
        "robust_worst_ratio": max(ratios),
        "robust_no_start_worse_than_1.05": max(ratios) <= MAX_RATIO,
        "robust_starts_below_lloyd": sum(r < 1.0 for r in ratios),
    }


# ---- the claims table ---------------------------------------------------------------------------
def _seconds(v: float | None) -> str:
    return "—" if v is None else f"{v:.2f}"


def _metres(v: float | None, digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _claims(row: dict[str, Any]) -> str:
    if row["controller"] not in FIXED_TIME:
        return ""
    marks = {True: "✓", False: "✗", None: "n/a"}
    return (f"s≤20 s {marks[row['claim_s_20s']]}, e≤30 s {marks[row['claim_e_30s']]}, "
            f"H<Lloyd {marks[row['claim_below_lloyd']]}")


# (header, row → text): one list drives the Markdown table; claims.json keeps the raw rows.
COLUMNS: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("start", lambda r: str(r["start"])),
    ("controller", lambda r: r["controller"]),
    ("‖s‖<0.05 settle (s)", lambda r: "" if r["controller"] == "lloyd" else _seconds(r["s_settle"])),
    ("‖e‖<0.5 reach / settle (s)",
     lambda r: f"{_seconds(r['e0.5_reach'])} / {_seconds(r['e0.5_settle'])}"),
    ("‖e‖<0.1 reach / settle (s)",
     lambda r: f"{_seconds(r['e0.1_reach'])} / {_seconds(r['e0.1_settle'])}"),
    ("max‖e‖ @30 s (m)", lambda r: _metres(r["e_at_30s"], 3)),
    ("max‖e‖ 30–60 s (m)", lambda r: _metres(r["e_max_after_30s"], 2)),
    ("H_t end", lambda r: f"{r['H_end']:.0f}"),
    ("H/Lloyd", lambda r: f"{r['H_ratio_lloyd']:.3f}"),
    ("Δp vs Lloyd (m)", lambda r: f"{r['dp_lloyd']:.1f}"),
    ("peak ‖u‖ (m/s)", lambda r: f"{r['peak_u']:.1f}"),
    ("peak ‖u‖/v_i", lambda r: f"{r['peak_u_over_v']:.3f}"),
    ("paper's claims", _claims),
)


def markdown(rows: list[dict[str, Any]], summary: dict[str, Any], bounds: dict[str, float],
             horizon: float, wall: float) -> str:
    yes = {True: "yes", False: "**no**", None: "n/a"}
    s = summary
    median = s["robust_median_e_at_30s"]
    intro = (
        f"Paper scenario, dt = 0.01 s, {horizon:g} s, {s['starts']} random starts. Fixed-time "
        f"bounds (corrected formulas): T1 = {bounds['T1']:.1f} s, T2 = {bounds['T2']:.1f} s. "
        "‖·‖ is the Euclidean norm of a robot's 2-vector and each time is for the worst robot; "
        '"reach" = first time below, "settle" = below from then to the end (— = never). '
        "Δp vs Lloyd: the largest distance between a robot's final position and its final "
        "position under Lloyd (a few metres or more: another local optimum). The e claim counts "
        "as held when ‖e‖ < 0.1 m is reached by 30 s."
    )
    checks = [
        (f"- paper mode: s settles within 20 s in every start: "
         f"{yes[s['paper_s_within_20s_all_starts']]}; e reaches 0.1 m within 30 s in every start: "
         f"{yes[s['paper_e_within_30s_all_starts']]}; peak ‖u‖ {s['paper_peak_u']:.0f} m/s "
         "against top speeds of 8–12 m/s."),
        (f"- robust mode: peak ‖u‖/v_i = {s['robust_peak_u_over_v']:.3f} "
         f"(≤ 1: {yes[s['robust_u_within_v']]}); median over starts of max‖e‖ at 30 s = "
         f"{'n/a' if median is None else f'{median:.3f} m'} "
         f"(< 0.5 m: {yes[s['robust_median_e_at_30s_below_0.5']]}; every start < 1 m: "
         f"{yes[s['robust_every_e_at_30s_below_1']]})."),
        (f"- H_t at the end summed over starts: paper mode "
         f"{s['H_end_sum']['fixed_time_paper']:.0f}, robust {s['H_end_sum']['fixed_time']:.0f}, "
         f"Lloyd {s['H_end_sum']['lloyd']:.0f} (robust below Lloyd: "
         f"{yes[s['robust_H_sum_below_lloyd']]}); robust ends below Lloyd in "
         f"{s['robust_starts_below_lloyd']} of {s['starts']} starts, worst ratio "
         f"{s['robust_worst_ratio']:.3f} (≤ {MAX_RATIO}: "
         f"{yes[s['robust_no_start_worse_than_1.05']]})."),
    ]
    losses = [r for r in rows if r["controller"] == "fixed_time" and r["H_ratio_lloyd"] >= 1.0]
    checks += [f"- start {r['start']}: robust ends above Lloyd (ratio {r['H_ratio_lloyd']:.3f}), "
               f"Δp vs Lloyd {r['dp_lloyd']:.1f} m" for r in losses]
    table = ["| " + " | ".join(h for h, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    table += ["| " + " | ".join(fmt(r) for _, fmt in COLUMNS) + " |" for r in rows]
    lines = ["# Reproduction of Sun et al. (2022), Section 5", "", intro, "", *table, "",
             "## Checks", "", *checks, "", f"Wall time {wall:.0f} s."]
    return "\n".join(lines) + "\n"


# ---- figures ------------------------------------------------------------------------------------
def _figure(width: float, height: float):
    from matplotlib.figure import Figure
    return Figure(figsize=(width, height), dpi=110, layout="constrained")


def _robot_colors(speeds: np.ndarray) -> np.ndarray:
    # The frames' speed colours, darkened: the ramp's middle is near-white, invisible on a plot.
    return 0.7 * speed_colors(speeds) / 255.0


def plot_fig3ad(run: Run, label: str, bounds: dict[str, float], path: Path) -> None:
    """s_x, s_y, e_x, e_y of every robot over time (Fig. 3a–d)."""
    speeds = run.speeds
    colors = _robot_colors(speeds)
    times = run.episode.times
    fig = _figure(10, 6.5)
    axes = fig.subplots(2, 2, sharex=True)
    panels = (("s_x", times[:-1], run.s[..., 0]), ("s_y", times[:-1], run.s[..., 1]),
              ("e_x", times, run.e[..., 0]), ("e_y", times, run.e[..., 1]))
    for ax, (name, t, values), letter in zip(axes.flat, panels, "abcd"):
        for i in range(values.shape[1]):
            ax.plot(t, values[:, i], color=colors[i], lw=1.1, label=f"robot {i} ({speeds[i]:g} m/s)")
        ax.axhline(0.0, color="0.5", lw=0.6)
        claim, bound = ((CLAIM_S_TIME, "T1") if name.startswith("s") else (CLAIM_E_TIME, "T2"))
        ax.axvline(claim, color="0.3", ls=":", lw=1, label=f"paper's claim ({claim:g} s)")
        ax.axvline(bounds[bound], color="0.3", ls="--", lw=1,
                   label=f"{bound} = {bounds[bound]:.1f} s")
        ax.set_ylabel(f"${name[0]}_{name[2]}$ (m)")
        ax.set_title(f"({letter}) ${name[0]}_{name[2]}$")
        if name.startswith("e"):
            ax.set_yscale("symlog", linthresh=0.1)
            ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    handles, labels = axes[1, 0].get_legend_handles_labels()
    axes[1, 0].legend(handles[-2:], labels[-2:], fontsize=7, loc="upper right")  # claim and T2
    fig.suptitle(f"Sliding surfaces and centroid errors, {label}, start seed {run.seed}")
    fig.savefig(path)


def plot_fig3ef(first: dict[str, Run], runs: list[dict[str, Run]], path: Path) -> None:
    """H_t over time (first start) and fixed-time's H_t relative to Lloyd's (every start)."""
    fig = _figure(11, 4.2)
    ax_h, ax_r = fig.subplots(1, 2)
    styles = {"fixed_time_paper": ("tab:blue", "--"), "fixed_time": ("tab:blue", "-"),
              "lloyd": ("tab:orange", "-")}
    for name, run in first.items():
        color, ls = styles[name]
        ax_h.plot(run.episode.times, run.episode.time_cost, color=color, ls=ls, label=CONTROLLERS[name][0])
    ax_h.set_yscale("log")
    ax_h.set(xlabel="t (s)", ylabel="$H_t$", title=f"(e) time-cost metric, seed {first['lloyd'].seed}")
    ax_h.legend(fontsize=8)
    for k, start in enumerate(runs):
        ratio = start["fixed_time"].episode.time_cost / start["lloyd"].episode.time_cost
        ax_r.plot(start["lloyd"].episode.times, ratio, lw=1, label=f"seed {start['lloyd'].seed}")
    ax_r.axhline(1.0, color="0.3", lw=0.8)
    ax_r.set(xlabel="t (s)", ylabel="$H_t$ fixed-time (robust) / $H_t$ Lloyd",
             title="(f) fixed-time against Lloyd, every start")
    ax_r.legend(fontsize=7, ncol=2)
    fig.savefig(path)


def plot_inputs(first: dict[str, Run], path: Path) -> None:
    """‖u_i‖ / v_i over time in both fixed-time modes: what the paper's claims need."""
    speeds = first["fixed_time"].speeds
    colors = _robot_colors(speeds)
    fig = _figure(10, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, name in zip(axes, FIXED_TIME):
        run = first[name]
        ratio = _norm(run.u) / speeds
        for i in range(ratio.shape[1]):
            ax.plot(run.episode.times[:-1], ratio[:, i], color=colors[i], lw=1,
                    label=f"robot {i} ({speeds[i]:g} m/s)")
        ax.axhline(1.0, color="0.3", ls="--", lw=1, label="top speed")
        ax.set_yscale("log")
        ax.set(xlabel="t (s)", title=CONTROLLERS[name][0])
    axes[0].set_ylabel("‖u_i‖ / v_i")
    axes[0].legend(fontsize=7)
    fig.savefig(path)


def plot_snapshots(run: Run, frame_times: np.ndarray, path: Path) -> None:
    """Coverage snapshots (Fig. 4) from the frames recorded along the run."""
    wanted = [t for t in SNAPSHOT_TIMES if t <= frame_times[-1] + 1e-9]
    if wanted[-1] < frame_times[-1] - 1e-9:
        wanted.append(float(frame_times[-1]))
    cols = min(3, len(wanted))
    rows = math.ceil(len(wanted) / cols)
    fig = _figure(3.2 * cols, 3.4 * rows)
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for ax in axes:
        ax.set_axis_off()
    for ax, t in zip(axes, wanted):
        ax.imshow(run.episode.frames[int(np.argmin(np.abs(frame_times - t)))])
        ax.set_title(f"t = {t:g} s", fontsize=9)
    fig.suptitle("Coverage, fixed-time robust mode: cells, risk ψ, robots (blue slow → red fast), "
                 "centroids (squares), objects (rings)", fontsize=9)
    fig.savefig(path)


# ---- the command --------------------------------------------------------------------------------
def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    if args.starts < 1:
        raise SystemExit("tocc reproduce: --starts must be at least 1")
    changes = {} if args.horizon is None else {"horizon": args.horizon}
    scenarios = {name: paper(saturate=saturate, **changes)
                 for name, (_, saturate) in CONTROLLERS.items()}
    base = scenarios["lloyd"]
    frame_every = max(1, round(GIF_PERIOD / base.step_period))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    bounds = fixed_time_bounds()._asdict()

    t0 = time.perf_counter()
    runs: list[dict[str, Run]] = []
    with tqdm(total=args.starts * len(CONTROLLERS), desc="tocc reproduce", unit="run") as bar:
        for k in range(args.starts):
            seed = args.seed + k
            start: dict[str, Run] = {}
            for name in CONTROLLERS:
                bar.set_postfix_str(f"seed {seed} {name}")
                # Frames only for the first start's robust run: the GIF and Fig. 4.
                frames = frame_every if (k == 0 and name == "fixed_time") else 0
                start[name] = run_one(name, scenarios[name], seed, frames)
                bar.update()
            runs.append(start)

    rows = [run_metrics(k, start[name], start["lloyd"], base.horizon)
            for k, start in enumerate(runs) for name in CONTROLLERS]
    summary = summarize(rows)
    first = runs[0]
    plot_fig3ad(first["fixed_time_paper"], "paper mode (unsaturated)", bounds,
                out / "fig3a-d_paper.png")
    plot_fig3ad(first["fixed_time"], "robust mode (‖u‖ ≤ v)", bounds, out / "fig3a-d_robust.png")
    plot_fig3ef(first, runs, out / "fig3ef_time_cost.png")
    plot_inputs(first, out / "input_norm.png")
    frame_times = first["fixed_time"].episode.times[::frame_every]
    if len(frame_times) < len(first["fixed_time"].episode.frames):
        frame_times = np.append(frame_times, first["fixed_time"].episode.times[-1])
    plot_snapshots(first["fixed_time"], frame_times, out / "fig4_snapshots.png")
    write_gif(first["fixed_time"].episode.frames, out / "coverage.gif", fps=GIF_FPS)
    wall = time.perf_counter() - t0

    report = {
        "scenario": base.to_dict(),
        "controllers": {name: {"label": label, "saturate": saturate}
                        for name, (label, saturate) in CONTROLLERS.items()},
        "seeds": [args.seed + k for k in range(args.starts)],
        "initial_positions": [start["lloyd"].episode.positions[0].tolist() for start in runs],
        "bounds": bounds,
        "thresholds": {"s": S_THRESHOLD, "e": list(E_THRESHOLDS)},
        "rows": rows,
        "summary": summary,
        "wall_seconds": wall,
    }
    (out / "claims.json").write_text(json.dumps(_json_safe(report), indent=2, ensure_ascii=False)
                                     + "\n", encoding="utf-8")
    table = markdown(rows, summary, bounds, base.horizon, wall)
    (out / "claims.md").write_text(table, encoding="utf-8")
    print(table)
    print(f"wrote {out}/: claims.md, claims.json, fig3a-d_paper.png, fig3a-d_robust.png, "
          f"fig3ef_time_cost.png, fig4_snapshots.png, input_norm.png, coverage.gif")
    return 0
