"""Partition kernel vs the plain numpy reference: time per call and peak extra memory, N × grid.

For every robot count N and grid n² it times ``partition`` (the fused numba kernel) and
``partition_numpy`` (N×G broadcasting) in the same run, as the median of repeated calls after a
warm-up, and gives their ratio (these machines are shared: compare ratios, not absolute times).
The kernel is also timed with ``precision="float32"`` labelling, in calls alternating with the
float64 ones (so both see the same load), with its speed-up and the fraction of cells whose
label differs from float64's.
The numpy reference is skipped ('n/a') where its temporaries would pass 4 GB. Memory: the peak
resident-set growth during one call, each measured in a fresh process (a warm heap would hide it;
numba's allocations are invisible to tracemalloc), and for numpy also its traced peak.

    python benchmarks/bench_kernel.py [--quick] [--out results.md] [--plot kernel.png]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np

from tocc_env import partition as part
from tocc_env.partition import partition, partition_numpy

ROBOTS = (4, 16, 64, 256, 1024)
GRIDS = (100, 200, 400, 1024)
QUICK = ((4, 100), (64, 200), (256, 400), (1024, 1024))
SIDE = 100.0
NUMPY_LIMIT = 4e9  # bytes: the reference holds about four (N, G) float64 arrays at its peak


def _scene(N: int, n: int, seed: int = 0):
    """Robots uniform in Q, speeds 8–12 m/s, and a risk field of a floor plus Gaussian bumps."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, SIDE, (N, 2))
    speeds = rng.uniform(8.0, 12.0, N)
    c = (np.arange(n) + 0.5) * (SIDE / n)
    dens = np.full((n, n), 0.1)
    for mx, my, s in rng.uniform((10, 10, 4), (90, 90, 12), (4, 3)):
        dens += np.outer(np.exp(-(c - my) ** 2 / (2 * s * s)), np.exp(-(c - mx) ** 2 / (2 * s * s)))
    return pos, speeds, dens


def _timed_pair(fa, fb, budget: float, max_repeats: int,
                min_repeats: int = 3) -> tuple[float, float, float, float]:
    """Median and best of ``fa`` and of ``fb``, called alternately after a warm-up of each."""
    t0 = time.perf_counter()
    fa()
    fb()
    first = time.perf_counter() - t0
    repeats = int(min(max_repeats, max(min_repeats, budget / max(first, 1e-9))))
    sa, sb = [], []
    for _ in range(repeats):
        for fn, samples in ((fa, sa), (fb, sb)):
            t0 = time.perf_counter()
            fn()
            samples.append(time.perf_counter() - t0)
    return statistics.median(sa), min(sa), statistics.median(sb), min(sb)


def _timed(fn, budget: float, max_repeats: int, min_repeats: int = 3,
           warm=None) -> tuple[float, float]:
    """Median and best of repeated calls after a warm-up (``warm(fn)`` if given): as many as fit
    ``budget`` seconds, at least ``min_repeats``."""
    t0 = time.perf_counter()
    if warm is None:
        fn()
    else:
        warm(fn)
    first = time.perf_counter() - t0
    repeats = int(min(max_repeats, max(min_repeats, budget / max(first, 1e-9))))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), min(samples)


def _rss_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _peak_rss_growth(fn) -> float | None:
    """Peak resident memory above the level before ``fn`` (bytes); Linux only, else None."""
    try:
        # Hand freed heap pages back first, so memory the call reuses shows up as growth.
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
    before = _rss_kib("VmRSS")
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # resets VmHWM, the peak, to the current resident size
    except OSError:
        return None
    fn()
    peak = _rss_kib("VmHWM")
    return None if before is None or peak is None else max(0, peak - before) * 1024.0


class _Traced:
    """A warm-up that also records the peak of the call's traced (numpy) allocations."""

    peak = 0.0

    def __call__(self, fn) -> None:
        tracemalloc.start()
        fn()
        self.peak = float(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()


def _mb(x: float | None) -> str:
    return "n/a" if x is None else f"{x / 1e6:.1f}"


def _ms(x: float | None) -> str:
    if x is None:
        return "n/a"
    return f"{x * 1e3:.3f}" if x < 0.01 else f"{x * 1e3:.1f}"


def _numpy_fits(N: int, n: int) -> bool:
    return 4 * N * n * n * 8 <= NUMPY_LIMIT


def _rss_in_fresh_process(N: int, n: int, which: str) -> float | None:
    """Peak RSS growth of one call, in a new interpreter whose heap has not been grown yet."""
    out = subprocess.run([sys.executable, __file__, "--rss", which, str(N), str(n)],
                         capture_output=True, text=True, check=False)
    try:
        return float(out.stdout.split()[-1])
    except (IndexError, ValueError):
        return None


def _rss_child(which: str, N: int, n: int) -> None:
    fn = partition if which == "kernel" else partition_numpy
    # Load the compiled code of both kernel paths first (one core below the parallel threshold,
    # both from it): it is not the call's own memory.
    for size in (32, 512):
        partition(*_scene(4, size), SIDE)
    pos, speeds, dens = _scene(N, n)
    print(_peak_rss_growth(lambda: fn(pos, speeds, dens, SIDE)))


def run_case(N: int, n: int, budget: float, max_repeats: int, min_repeats: int) -> dict:
    pos, speeds, dens = _scene(N, n)
    call = lambda: partition(pos, speeds, dens, SIDE)
    call32 = lambda: partition(pos, speeds, dens, SIDE, precision="float32")
    row = {"N": N, "n": n, "path": "2 cores" if part._uses_parallel(n) else "1 core"}
    row["kernel"], row["kernel_best"], row["f32"], row["f32_best"] = _timed_pair(
        call, call32, budget, max_repeats)
    row["f32_diff"] = float(np.mean(call().labels != call32().labels))
    row["kernel_rss"] = _rss_in_fresh_process(N, n, "kernel")
    if not _numpy_fits(N, n):
        row["numpy"] = row["numpy_rss"] = row["numpy_traced"] = None
    else:
        ref = lambda: partition_numpy(pos, speeds, dens, SIDE)
        traced = _Traced()
        row["numpy"], _ = _timed(ref, budget, max_repeats, min_repeats, warm=traced)
        row["numpy_traced"] = traced.peak
        row["numpy_rss"] = _rss_in_fresh_process(N, n, "numpy")
    return row


def _fraction(x: float) -> str:
    return "0" if x == 0 else f"{x:.1e}"


def table(rows: list[dict]) -> str:
    lines = [
        ("| N | grid | kernel ms | (best) | float32 ms | (best) | × float64 | float32 labels "
         "differing | numpy ms | × numpy | kernel peak RSS MB | numpy peak RSS MB "
         "| numpy traced MB | kernel path |"),
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        ratio = "n/a" if r["numpy"] is None else f"{r['numpy'] / r['kernel']:.0f}×"
        lines.append(
            f"| {r['N']} | {r['n']}² | {_ms(r['kernel'])} | {_ms(r['kernel_best'])} "
            f"| {_ms(r['f32'])} | {_ms(r['f32_best'])} | {r['kernel'] / r['f32']:.2f}× "
            f"| {_fraction(r['f32_diff'])} "
            f"| {_ms(r['numpy'])} | {ratio} "
            f"| {_mb(r['kernel_rss'])} | {_mb(r['numpy_rss'])} | {_mb(r['numpy_traced'])} "
            f"| {r['path']} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, by_cells) = plt.subplots(1, 2, figsize=(13, 4.8))
    for k, N in enumerate(sorted({r["N"] for r in rows})):
        sub = sorted((r for r in rows if r["N"] == N), key=lambda r: r["n"])
        by_cells.loglog([r["n"] ** 2 for r in sub], [r["kernel"] * 1e3 for r in sub], "o-",
                        color=f"C{k}", label=f"N = {N}")
    # A slope-1 guide: growth at most linear in cells means no steeper than it.
    cells = np.array(sorted({r["n"] ** 2 for r in rows}), dtype=float)
    low = min(r["kernel"] for r in rows) * 1e3
    by_cells.loglog(cells, low * cells / cells[0], "k--", alpha=0.5, label="∝ cells")
    by_cells.set_xlabel("grid cells")
    by_cells.set_ylabel("kernel time per call, ms")
    by_cells.set_title("kernel time vs grid cells (1024²: 2 cores)")
    by_cells.grid(True, which="both", alpha=0.3)
    by_cells.legend(fontsize=8)
    for k, n in enumerate(sorted({r["n"] for r in rows})):
        sub = sorted((r for r in rows if r["n"] == n), key=lambda r: r["N"])
        color = f"C{k}"
        ax.loglog([r["N"] for r in sub], [r["kernel"] * 1e3 for r in sub], "o-", color=color,
                  label=f"kernel {n}²")
        ax.loglog([r["N"] for r in sub], [r["f32"] * 1e3 for r in sub], "^:", color=color,
                  label=f"kernel float32 {n}²")
        ref = [r for r in sub if r["numpy"] is not None]
        if ref:
            ax.loglog([r["N"] for r in ref], [r["numpy"] * 1e3 for r in ref], "s--", color=color,
                      alpha=0.6, label=f"numpy {n}²")
    ax.set_xlabel("robots N")
    ax.set_ylabel("time per call, ms")
    ax.set_title("partition: fused numba kernel vs numpy broadcasting")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="only N/grid = 4/100², 64/200², 256/400², 1024/1024² (< 30 s)")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds of repeats per timing (default 1, or 0.3 with --quick)")
    ap.add_argument("--max-repeats", type=int, default=2000)
    ap.add_argument("--out", type=Path, help="also write the Markdown table to this file")
    ap.add_argument("--plot", type=Path, help="PNG of time vs N per grid and of time per cell vs "
                                              "grid cells (default: --out as .png)")
    ap.add_argument("--rss", nargs=3, metavar=("WHICH", "N", "n"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rss:
        _rss_child(args.rss[0], int(args.rss[1]), int(args.rss[2]))
        return
    budget = args.budget if args.budget is not None else (0.3 if args.quick else 1.0)
    cases = QUICK if args.quick else [(N, n) for n in GRIDS for N in ROBOTS]

    t0 = time.perf_counter()
    partition(*_scene(4, 32), SIDE)  # compile (or load the cache) outside any timing
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    partition(*_scene(4, 32), SIDE, precision="float32")
    compile32_s = time.perf_counter() - t0
    rows = []
    for N, n in cases:
        rows.append(run_case(N, n, budget, args.max_repeats, 2 if args.quick else 3))
        print(f"  N={N:5d} n={n:5d}: kernel {_ms(rows[-1]['kernel'])} ms, "
              f"float32 {_ms(rows[-1]['f32'])} ms, numpy {_ms(rows[-1]['numpy'])} ms",
              file=sys.stderr, flush=True)

    header = (f"Partition kernel benchmark: numba {numba.__version__}, numpy {np.__version__}, "
              f"{numba.get_num_threads()} numba threads on {os.cpu_count()} CPUs; "
              f"first call (compile or cache load) {compile_s:.1f} s, "
              f"first float32 call {compile32_s:.1f} s; "
              f"median of repeats after a warm-up, '(best)' the fastest; ratios of medians; "
              f"float32 timed alternately with float64.")
    text = f"{header}\n\n{table(rows)}\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    png = args.plot or (args.out.with_suffix(".png") if args.out else None)
    if png:
        plot(rows, png)
        print(f"plot: {png}", file=sys.stderr)


if __name__ == "__main__":
    main()
