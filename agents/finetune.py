"""``tocc finetune``: evolution strategies on the team reward, from a saved GNN agent.

    tocc finetune --init runs/gnn/best.pt --out runs/ft --iterations 15 --pairs 8 [--resume]

DAgger (``tocc imitate``) teaches the network what the planner does; this step improves it on
what the team is scored on, the episode-mean H_t. It is antithetic evolution strategies (Salimans
et al. 2017) over a subset of the weights (``--params``: the head's last layer, its bias alone,
the whole head, or everything). Iteration k draws ``--pairs`` noise vectors ε_j and as many
training worlds, and runs θ + σε_j and θ − σε_j on the *same* world from the same start
(common random numbers: what is left of their difference is the effect of ε_j, not of the
world). An episode's fitness is −H̄_t(policy) / H̄_t(greedy) on that world and start, so
worlds of 2 and 32 robots weigh alike; greedy is deterministic and its score is computed once
per world. The 2·pairs fitnesses are replaced by centered ranks, ĝ = Σ_j (r_j⁺ − r_j⁻) ε_j /
(2·pairs·σ) estimates the gradient of the smoothed fitness, and Adam (``--lr``) climbs it.

A relocation model (``tocc imitate --head relocation``) is tuned the same way: ES moves the
scores of its head, and its decision rule, the card's ``threshold``, ``replan_period`` and
``radius``, is kept, written again on every tuned card and acted on in every episode.

Worlds: a pool of ``--pool`` worlds of :func:`agents.imitation.training_world` (the randomized
family with ``--sizes`` robots, a share ``--paper-fraction`` of paper starts ≥ 100000), with
``--horizon`` s episodes; iteration k samples its worlds from the pool. Validation, after every
update: the paper's starts 2000, 2001, … (``--validation-starts``) and ``--validation-worlds``
randomized worlds of the training family drawn from their own stream (never in the pool, never a
held-out seed ≥ 10000), all ``--validation-horizon`` s long, scored as the mean of H̄_t / greedy's
(each record's ``validation_parts`` splits it as ``tocc imitate`` does: Σ H̄_t / Σ greedy's over
the paper starts, the mean ratio over the worlds, and the mean of the two).
The starting model is scored the same way first, so ``best.pt`` is never worse on validation
than ``--init``.

Files in OUT: ``model.pt``/``.json`` (the latest network; the card keeps ``--init``'s
``training`` and adds a ``finetune`` entry), ``best.pt``/``.json`` (the best on validation,
``--init`` itself until an update beats it), ``progress.json`` (greedy's scores, and per
iteration: its worlds, fitness statistics, validation, wall time) and ``state/<k>.pt`` (the
weights and Adam's moments after the k iterations done; older ones are removed). Every file is
written atomically, ``progress.json`` last, and ``--resume`` continues after the last iteration
it lists (with the arguments it recorded; only ``--iterations`` and ``--workers`` may change),
bit-identical to a run that was never interrupted. Everything is deterministic in ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.imitation import (
    DEFAULT_VALIDATION_STARTS,
    VALIDATION_STARTS,
    cost_of,
    parallel_map,
    refuse,
    restore_arguments,
    training_world,
    validation_ratios,
    validation_set,
)
from tocc_env._io import atomic_write
from tocc_env.scenario import Scenario

PARAMS = ("last", "bias", "head", "all")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--init", type=Path, required=True,
                   help="the GNN model to start from (a .pt with its .json card, e.g. from "
                   "`tocc imitate`)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--resume", action="store_true",
                   help="continue after the last iteration in OUT/progress.json")
    p.add_argument("--iterations", type=int, default=15, help="ES updates in all")
    p.add_argument("--pairs", type=int, default=8,
                   help="antithetic pairs (so 2× episodes) per update, each on its own world")
    p.add_argument("--sigma", type=float, default=0.005, help="noise scale on the weights")
    p.add_argument("--lr", type=float, default=0.002, help="Adam's step size")
    p.add_argument("--params", choices=PARAMS, default="last",
                   help="the weights to tune: the head's last layer, its bias (one offset per "
                   "output), the head, or all")
    p.add_argument("--pool", type=int, default=48, help="training worlds to sample from")
    p.add_argument("--sizes", type=int, nargs=2, default=[2, 32], metavar=("MIN", "MAX"),
                   help="team sizes of the randomized worlds (inclusive)")
    p.add_argument("--paper-fraction", type=float, default=0.25,
                   help="share of the pool on the paper's scenario (random starts)")
    p.add_argument("--horizon", type=float, default=30.0, help="s per training episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--validation-starts", type=int, default=DEFAULT_VALIDATION_STARTS,
                   choices=range(len(VALIDATION_STARTS) + 1), metavar="K",
                   help=f"paper starts 2000, 2001, … to validate on, 0–{len(VALIDATION_STARTS)} "
                   f"(default {DEFAULT_VALIDATION_STARTS})")
    p.add_argument("--validation-worlds", type=int, default=2,
                   help="randomized training-family worlds to validate on (not in the pool)")
    p.add_argument("--validation-horizon", type=float, default=60.0,
                   help="s per validation episode (60: the benchmark's)")
    p.add_argument("--workers", type=int, default=1, help="processes for the episodes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> None:
    """Refuse arguments that cannot make a run, naming the argument."""
    refuse("finetune", [
        (args.iterations < 0, "--iterations must be ≥ 0"),
        (args.pairs < 1, "--pairs must be ≥ 1"),
        (not args.sigma > 0, "--sigma must be > 0"),
        (not args.lr > 0, "--lr must be > 0"),
        (args.pool < 1, "--pool must be ≥ 1"),
        (not 1 <= args.sizes[0] <= args.sizes[1], "--sizes needs 1 ≤ MIN ≤ MAX"),
        (not 0.0 <= args.paper_fraction <= 1.0, "--paper-fraction must be in [0, 1]"),
        (not args.horizon > 0, "--horizon must be > 0"),
        (args.validation_worlds < 0, "--validation-worlds must be ≥ 0"),
        (not args.validation_horizon > 0, "--validation-horizon must be > 0"),
        (args.workers < 1, "--workers must be ≥ 1"),
    ])


def _config(card: dict[str, Any]) -> dict[str, Any]:
    """The network config of ``agents.imitation`` for a model card."""
    from tocc_env.observation import ObservationLayout
    if int(card["risk_patch"]) != ObservationLayout().patch:
        raise SystemExit(f"tocc finetune: models with risk_patch {card['risk_patch']} are not "
                         "supported (training episodes use the default observation)")
    config = {"neighbors": int(card["n_neighbors"]), "risk_map": int(card["risk_map"]),
              "risk_rate": bool(card.get("risk_rate", False)),
              "hidden": int(card["hidden"]), "rounds": int(card["rounds"]),
              "repeat": int(card["action_repeat"]), "greedy_radius": card["greedy_radius"],
              "inputs": str(card.get("inputs", "side"))}
    head = card.get("head", "action")
    if head == "relocation":
        from agents.gnn_policy import relocation_rule
        return {**config, "head": head, **relocation_rule(card)}
    if head != "action":
        raise SystemExit(f"tocc finetune: models with head {head!r} are not supported "
                         "(known: 'action', 'relocation')")
    return config


def tuned_names(net: Any, params: str) -> list[str]:
    """The names of the parameters ``--params`` tunes, in ``net.named_parameters()`` order."""
    last = f"head.{len(net.head) - 1}."
    if params == "bias":
        return [last + "bias"]
    prefix = {"last": last, "head": "head.", "all": ""}[params]
    return [n for n, _ in net.named_parameters() if n.startswith(prefix)]


def _weights(net: Any, names: list[str], flat: Any) -> dict[str, Any]:
    """The network's state dict with the tuned parameters taken from the flat vector."""
    weights = {n: t.clone() for n, t in net.state_dict().items()}
    at = 0
    for n in names:
        size = weights[n].numel()
        weights[n] = flat[at:at + size].reshape(weights[n].shape).clone()
        at += size
    return weights


def centered_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks of ``x`` scaled to [−0.5, 0.5] (ties broken by position): ES's fitness shaping."""
    ranks = np.empty(len(x))
    ranks[np.argsort(x, kind="stable")] = np.arange(len(x))
    return ranks / max(len(x) - 1, 1) - 0.5


def _validation_set(args: argparse.Namespace) -> list[tuple[Scenario | str, int]]:
    return validation_set(args.validation_starts, args.validation_worlds, seed=args.seed,
                          sizes=tuple(args.sizes), horizon=args.validation_horizon)


def _start(args: argparse.Namespace) -> dict[str, Any]:
    """A new run's progress record, or the recorded one with its arguments put back (resume)."""
    progress_path = args.out / "progress.json"
    if args.resume:
        if not progress_path.is_file():
            raise SystemExit(f"tocc finetune --resume: {progress_path} does not exist")
        progress = json.loads(progress_path.read_text())
        restore_arguments(args, progress["arguments"])
        args.init = Path(args.init)
        return progress
    if progress_path.exists():
        raise SystemExit(f"tocc finetune: {args.out} holds a run already: pass --resume, or "
                         "another --out")
    return {"arguments": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "greedy_pool": {}, "validation_greedy": None, "initial": None, "iterations": []}


def run(args: argparse.Namespace) -> int:
    import numba
    import torch
    # This process runs episodes too (--workers 1): one thread for numba and torch, as a worker
    # has, and the caller's settings back afterwards (tests and scripts go on in this process).
    threads = numba.get_num_threads(), torch.get_num_threads()
    numba.set_num_threads(1)
    torch.set_num_threads(1)
    try:
        return _run(args)
    finally:
        numba.set_num_threads(threads[0])
        torch.set_num_threads(threads[1])


def _run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from agents.checkpoints import ModelLoadError
    from agents.gnn_policy import read_gnn, relocation_rule, save_gnn
    progress = _start(args)
    _check(args)
    if not args.init.is_file():
        raise SystemExit(f"tocc finetune --init: {args.init} does not exist")
    try:
        net, init_card = read_gnn(args.init)
    except ModelLoadError as exc:
        raise SystemExit(f"tocc finetune --init: {exc}") from None
    cfg = _config(init_card)
    names = tuned_names(net, args.params)
    done = len(progress["iterations"])
    theta = torch.nn.Parameter(torch.nn.utils.parameters_to_vector(
        [dict(net.named_parameters())[n] for n in names]).detach().clone())
    adam = torch.optim.Adam([theta], lr=args.lr)
    state_dir = args.out / "state"
    if done:
        state = torch.load(state_dir / f"{done}.pt", weights_only=True)
        net.load_state_dict(state["weights"])
        theta.data.copy_(torch.nn.utils.parameters_to_vector(
            [dict(net.named_parameters())[n] for n in names]))
        adam.load_state_dict(state["adam"])
    state_dir.mkdir(parents=True, exist_ok=True)

    # The tuned model acts, and is saved, with its start's decision rule.
    decision = relocation_rule(init_card) if cfg.get("head") == "relocation" else {}

    def card(iterations: int, ratio: float | None) -> dict[str, Any]:
        return {**decision, "training": init_card.get("training"),
                "finetune": {"recipe": "antithetic evolution strategies on the team reward",
                             "iterations": iterations, "arguments": progress["arguments"],
                             "validation_x_greedy": ratio}}

    def commit() -> None:
        with atomic_write(args.out / "progress.json") as fh:
            fh.write(json.dumps(progress, indent=1) + "\n")

    validation = _validation_set(args)
    start_wall = time.perf_counter() - sum(it["wall_s"] for it in progress["iterations"])
    bar = tqdm(total=args.iterations * 2 * args.pairs, initial=done * 2 * args.pairs,
               desc="finetune", unit="episode", disable=args.no_progress)
    with parallel_map(args.workers) as each:

        def validate(weights: dict[str, Any] | None) -> tuple[list[float], float | None]:
            scores = list(each(cost_of, [(w, s, weights, cfg) for w, s in validation]))
            ratios = [h / g for h, g in zip(scores, progress["validation_greedy"])]
            return scores, (float(np.mean(ratios)) if ratios else None)

        def parts(scores: list[float]) -> dict[str, float]:
            return validation_ratios(scores, progress["validation_greedy"],
                                     min(args.validation_starts, len(scores)))

        if progress["initial"] is None:
            progress["validation_greedy"] = list(each(cost_of, [(w, s, None, cfg)
                                                               for w, s in validation]))
            scores, ratio = validate(net.state_dict())
            progress["initial"] = {"validation": scores, "x_greedy": ratio,
                                   "validation_parts": parts(scores)}
            save_gnn(net, args.out / "best.pt", action_repeat=cfg["repeat"], extra=card(0, ratio))
            commit()
        for k in range(done, args.iterations):
            t0 = time.perf_counter()
            rng = np.random.default_rng([args.seed, k])
            tasks = [int(i) for i in rng.choice(args.pool, size=args.pairs,
                                                replace=args.pairs > args.pool)]
            noise = torch.as_tensor(rng.standard_normal((args.pairs, len(theta)),
                                                        dtype=np.float32))
            worlds = {i: training_world(i, args.seed, tuple(args.sizes), args.paper_fraction,
                                        args.horizon) for i in tasks}
            new = [i for i in dict.fromkeys(tasks) if str(i) not in progress["greedy_pool"]]
            jobs = [(*worlds[i], None, cfg) for i in new]
            for sign in (1.0, -1.0):
                jobs += [(*worlds[i], _weights(net, names, theta.detach() + sign * args.sigma * e),
                          cfg) for i, e in zip(tasks, noise)]
            costs = []
            for c in each(cost_of, jobs):
                costs.append(c)
                bar.update(len(costs) > len(new))
            progress["greedy_pool"].update({str(i): c for i, c in zip(new, costs)})
            greedy = np.array([progress["greedy_pool"][str(i)] for i in tasks] * 2)
            fitness = -np.array(costs[len(new):]) / greedy
            ranks = centered_ranks(fitness)
            gradient = (torch.as_tensor(ranks[:args.pairs] - ranks[args.pairs:],
                                        dtype=torch.float32) @ noise) / (2 * args.pairs * args.sigma)
            before = theta.detach().clone()
            adam.zero_grad()
            theta.grad = -gradient   # Adam descends; ES climbs the fitness
            adam.step()
            torch.nn.utils.vector_to_parameters(theta.detach(),
                                                [dict(net.named_parameters())[n] for n in names])
            scores, ratio = validate(net.state_dict())
            record = {"iteration": k, "worlds": tasks,
                      "fitness": {"mean": float(fitness.mean()), "std": float(fitness.std()),
                                  "min": float(fitness.min()), "max": float(fitness.max())},
                      "step_norm": float((theta.detach() - before).norm()),
                      "validation": scores, "x_greedy": ratio,
                      "validation_parts": parts(scores), "wall_s": time.perf_counter() - t0}
            save_gnn(net, args.out / "model.pt", action_repeat=cfg["repeat"],
                     extra=card(k + 1, ratio))
            best = min([it["x_greedy"] for it in progress["iterations"]
                        if it["x_greedy"] is not None]
                       + [progress["initial"]["x_greedy"] or np.inf])
            if ratio is not None and ratio < best:
                save_gnn(net, args.out / "best.pt", action_repeat=cfg["repeat"],
                         extra=card(k + 1, ratio))
            with atomic_write(state_dir / f"{k + 1}.pt", "wb") as fh:
                torch.save({"weights": net.state_dict(), "adam": adam.state_dict()}, fh)
            progress["iterations"].append(record)
            commit()
            # Only the state progress.json points at is needed to resume.
            (state_dir / f"{k}.pt").unlink(missing_ok=True)
            tqdm.write(f"iteration {k}: fitness {record['fitness']['mean']:.4f} "
                       f"(± {record['fitness']['std']:.4f}), validation "
                       f"{ratio if ratio is None else round(ratio, 4)}x greedy, "
                       f"{record['wall_s']:.0f} s, {time.perf_counter() - start_wall:.0f} s in all")
    bar.close()
    return 0
