"""``tocc docs-figures``: every image on the documentation site, made by the code.

Each :class:`Figure` names the files it writes under ``docs/figures/`` and the command that makes
them; :data:`FIGURES` lists them all, and ``tests/test_docs.py`` checks that every image the
built site shows is one of their outputs, so no page shows a hand-made image. Run from the
repository root (the examples and benchmark scripts live there, beside ``docs/``)::

    tocc docs-figures              # the frames: scenarios, maps, real robots (about a minute)
    tocc docs-figures --all        # and the measured figures: benchmark, reproduction, speed (hours)
    tocc docs-figures benchmark    # one of them by name; --list names them all

The frames are rendered by :mod:`tocc_env.rendering` from short episodes. The measured figures
are rewritten by the commands that measure them (``tocc benchmark``, ``tocc reproduce``,
``benchmarks/*.py``), so they are as slow as those: a whole benchmark takes about 15 minutes on
two cores. ``--smoke`` makes the frames from episodes of half a second (the tests use it; the
measured figures ignore it).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = Path("docs/figures")
FRAME = 360   # pixels per frame in the scenario figures


@dataclass(frozen=True)
class Figure:
    """One job: the ``outputs`` (paths under the figures folder) that ``make(out, smoke)`` writes.

    ``quick`` jobs run by default; the others (measurements) only by name or with ``--all``.
    ``command`` is what the job runs, for ``--list`` and the pages.
    """

    name: str
    outputs: tuple[str, ...]
    command: str
    quick: bool
    make: Callable[[Path, bool], None]


def _frames(scenarios: Sequence, seconds: float, seed: int = 1000) -> list:
    """A frame of each scenario after ``seconds`` of the fixed-time controller (robust mode)."""
    import tocc_env
    from baselines import make_policy

    frames = []
    for scenario in scenarios:
        env = tocc_env.parallel_env(scenario, horizon=max(seconds, scenario.step_period),
                                    render_mode="rgb_array")
        policy = make_policy("fixed_time", env.scenario)
        obs, _ = env.reset(seed=seed)
        policy.reset()
        while env.agents:
            obs, *_ = env.step(policy({a: obs[a] for a in env.agents}))
        frames.append(env.sim.frame(FRAME))
    return frames


def _save_row(frames: list, path: Path) -> None:
    import numpy as np
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    gap = np.full((frames[0].shape[0], 8, 3), 255, dtype=np.uint8)
    row = [part for f in frames for part in (f, gap)][:-1]
    Image.fromarray(np.concatenate(row, axis=1)).save(path)
    print(f"wrote {path}")


def _paper(out: Path, smoke: bool) -> None:
    from tocc_env import scenarios

    sc = scenarios.paper()
    _save_row([*_frames([sc], 0.0), *_frames([sc], 0.5 if smoke else 10.0)],
              out / "scenarios" / "paper.png")


def _randomized(out: Path, smoke: bool) -> None:
    from tocc_env import scenarios

    seconds = 0.5 if smoke else 10.0
    _save_row(_frames([scenarios.randomized(s) for s in (10000, 10001, 10002)], seconds),
              out / "scenarios" / "randomized.png")
    _save_row(_frames([scenarios.randomized_obstacles(s) for s in (10000, 10001, 10002)],
                      seconds), out / "scenarios" / "randomized_obstacles.png")


def _script(*argv: str, smoke_argv: Sequence[str] = ()) -> Callable[[Path, bool], None]:
    """A job that runs ``argv`` (``{out}`` replaced by the figures folder) from the repository
    root, with ``smoke_argv`` appended under ``--smoke``."""

    def make(out: Path, smoke: bool) -> None:
        args = [a.replace("{out}", str(out)) for a in argv] + (list(smoke_argv) if smoke else [])
        command = [sys.executable, *args]
        print("$ python", " ".join(args), flush=True)
        subprocess.run(command, cwd=ROOT, check=True)

    return make


def _benchmark(out: Path, smoke: bool) -> None:
    """The whole ``tocc benchmark`` into ``results/benchmark``; its table and figure, and a
    screenshot of its report page, into ``OUT/benchmark``."""
    results = ROOT / "results" / "benchmark"
    _script("-m", "agents.cli", "benchmark", "--out", str(results))(out, False)
    target = out / "benchmark"
    target.mkdir(parents=True, exist_ok=True)
    for name in ("table.md", "time_cost.png"):
        shutil.copyfile(results / name, target / name)
    screenshot(results / "index.html", target / "report.png")


def screenshot(page: Path, path: Path, width: int = 1280, height: int = 1800) -> None:
    """A PNG of ``page`` as headless Chromium (Debian's ``chromium``) shows it."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        raise SystemExit("the report screenshot needs chromium: apt-get install -y chromium")
    path.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update",
                    "--disable-sync", "--hide-scrollbars", f"--window-size={width},{height}",
                    f"--screenshot={path.resolve()}", page.resolve().as_uri()],
                   check=True, capture_output=True, timeout=120)
    print(f"wrote {path}")


FIGURES: tuple[Figure, ...] = (
    Figure("paper", ("scenarios/paper.png",), "tocc_env.rendering frames", True, _paper),
    Figure("randomized", ("scenarios/randomized.png", "scenarios/randomized_obstacles.png"),
           "tocc_env.rendering frames", True, _randomized),
    Figure("maps", ("maps.png",), "python examples/maps.py --out docs/figures/maps.png", True,
           _script("examples/maps.py", "--out", "{out}/maps.png",
                   smoke_argv=["--horizon", "0.5"])),
    Figure("real-robots", ("real_robots.png",),
           "python examples/real_robots.py --out docs/figures/real_robots.png", True,
           _script("examples/real_robots.py", "--out", "{out}/real_robots.png",
                   smoke_argv=["--horizon", "0.5"])),
    Figure("reproduce", ("fig3a-d_paper.png", "fig3a-d_robust.png", "fig3ef_time_cost.png",
                         "fig4_snapshots.png", "input_norm.png", "coverage.gif"),
           "tocc reproduce --starts 6 --seed 0 --out docs/figures", False,
           _script("-m", "agents.cli", "reproduce", "--starts", "6", "--seed", "0", "--out",
                   "{out}")),
    Figure("benchmark", ("benchmark/time_cost.png", "benchmark/report.png"),
           "tocc benchmark (then its table, figure and a screenshot of index.html)", False,
           _benchmark),
    Figure("response-times", ("response_times/response_times.png",),
           "python -m agents.response_times --out docs/figures/response_times", False,
           _script("-m", "agents.response_times", "--out", "{out}/response_times")),
    Figure("kernel", ("kernel.png",),
           "python benchmarks/bench_kernel.py --out docs/figures/kernel.md --plot "
           "docs/figures/kernel.png", False,
           _script("benchmarks/bench_kernel.py", "--out", "{out}/kernel.md", "--plot",
                   "{out}/kernel.png")),
    Figure("bench-scale", ("bench_scale.png",),
           "python benchmarks/bench_scale.py --out docs/figures", False,
           _script("benchmarks/bench_scale.py", "--out", "{out}")),
)


def outputs() -> dict[str, str]:
    """Every file a figure job writes (its path under the figures folder) → the job's name."""
    return {path: f.name for f in FIGURES for path in f.outputs}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    names = [f.name for f in FIGURES]
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"figures to make (default: the quick ones); of {names}")
    parser.add_argument("--all", action="store_true", help="every figure, the measured ones too")
    parser.add_argument("--list", action="store_true", help="list the figures and stop")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="the figures folder (default: %(default)s)")
    parser.add_argument("--smoke", action="store_true",
                        help="frames from episodes of half a second (a check, not the figures)")


def run(args: argparse.Namespace) -> int:
    if args.list:
        for f in FIGURES:
            kind = "quick" if f.quick else "measured"
            print(f"{f.name:15s} {kind:9s} {', '.join(f.outputs)}\n{'':25s} {f.command}")
        return 0
    if args.all:
        chosen = list(FIGURES)
    elif args.names:
        chosen = [f for f in FIGURES if f.name in args.names]
    else:
        chosen = [f for f in FIGURES if f.quick]
    unknown = sorted(set(args.names) - {f.name for f in FIGURES})
    if unknown:
        print(f"tocc docs-figures: unknown figure(s) {unknown}; allowed: "
              f"{[f.name for f in FIGURES]}", file=sys.stderr)
        return 2
    out = args.out if args.out.is_absolute() else Path.cwd() / args.out
    for f in chosen:
        f.make(out, args.smoke)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``tocc docs-figures`` with ``argv``; returns the exit status."""
    from agents.cli import main as cli

    return cli(["docs-figures", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
