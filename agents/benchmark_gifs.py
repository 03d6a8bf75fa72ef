"""Coverage GIFs for the benchmark report: each policy on the same start.

The start is the first requested seed of the accident-free paper scenario, so each GIF replays
exactly the episode of that benchmark row (same scenario, policy and seed give the same
trajectory). A GIF's file name is a hash of the cell's config, its seed and the GIF settings: a
rerun with nothing changed reuses the file, and any change records it again.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import tocc_env
from agents.benchmark_cells import Cell
from agents.benchmark_run import cell_policy, execute, observation_options
from tocc_env.rendering import write_gif
from tocc_env.rollout import run_episode

GIF_SIZE = 200      # px; six policies' GIFs stay a few MB inlined in the page
GIF_FRAMES = 60     # frames over the episode (one a second on the paper's 60 s)
GIF_FPS = 10
GIF_SCENARIO = "paper"
_PREFIX = "coverage-"


def gif_cells(cells: Sequence[Cell]) -> list[Cell]:
    """Each policy's cell on the accident-free paper scenario from the first requested seed."""
    first: dict[str, Cell] = {}
    for cell in cells:
        if cell.scenario_name == GIF_SCENARIO:
            first.setdefault(cell.policy, cell)
    return list(first.values())


def gif_name(cell: Cell) -> str:
    """The file name of the cell's GIF: it changes with the cell's config, seed or GIF settings."""
    body = json.dumps([cell.config, cell.seed, GIF_SIZE, GIF_FRAMES, GIF_FPS])
    return f"{_PREFIX}{hashlib.sha256(body.encode()).hexdigest()[:12]}.gif"


def record_gif(job: tuple[Cell, Path]) -> Path:
    """Replay the cell's episode with frames and write them to the job's path as a GIF."""
    cell, path = job
    policy = cell_policy(cell)
    env = tocc_env.parallel_env(cell.scenario, **observation_options(policy))
    every = max(1, cell.scenario.max_steps // GIF_FRAMES)
    episode = run_episode(env, policy, seed=cell.seed, frame_every=every, frame_size=GIF_SIZE)
    env.close()
    return write_gif(episode.frames, path, fps=GIF_FPS)


def coverage_gifs(cells: Sequence[Cell], folder: Path, *, workers: int = 1
                  ) -> tuple[dict[str, Path], list[tuple[tuple[str, str, int], str]]]:
    """Record (or reuse) a GIF per policy in ``folder``; return {policy: GIF} and the failures.

    GIFs in ``folder`` that no requested policy uses any more are removed: the folder holds the
    GIFs of the latest report.
    """
    wanted = {cell: folder / gif_name(cell) for cell in gif_cells(cells)}
    todo = [(cell, path) for cell, path in wanted.items() if not path.is_file()]
    failures = []
    for (cell, _), _, error in execute(record_gif, todo, min(workers, len(todo))):
        if error:
            failures.append(((cell.policy, f"{GIF_SCENARIO} (coverage GIF)", cell.seed), error))
            print(f"error: coverage GIF of {cell.policy}: {error}", file=sys.stderr)
    keep = set(wanted.values())
    for stale in folder.glob(f"{_PREFIX}*.gif"):
        if stale not in keep:
            stale.unlink()
    return {cell.policy: path for cell, path in wanted.items() if path.is_file()}, failures
