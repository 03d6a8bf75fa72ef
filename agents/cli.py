"""The ``tocc`` command: ``tocc reproduce``, ``tocc train``, ``tocc benchmark``.

Each subcommand lives in its own module with ``add_arguments(parser)`` and ``run(args)``; they are
imported only when chosen, so ``tocc --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "reproduce": ("agents.reproduce", "reproduce the paper's Section 5 (figures, GIF, claims table)"),
    "train": ("agents.train", "train an RL agent (PPO by default) with checkpoints and resume"),
    "benchmark": ("agents.benchmark", "benchmark every policy on the paper's and held-out scenarios"),
    "imitate": ("agents.imitation", "DAgger from the planner into the GNN agent (any team size)"),
    "finetune": ("agents.finetune", "evolution strategies on the team reward, from a GNN model"),
    "room": ("agents.room", "where the room to learn is: H_t above the best configurations found"),
    "train-rllib": ("agents.rllib_train", "distributed PPO with RLlib (Ray; the 'distributed' extra)"),
    "docs-figures": ("agents.docs_figures", "make the documentation site's figures (docs/figures)"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tocc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    argv = sys.argv[1:] if argv is None else argv
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            importlib.import_module(module).add_arguments(p)
    args = parser.parse_args(argv)
    return int(importlib.import_module(COMMANDS[args.command][0]).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
