"""The message-passing agent behind the policy protocol, and its files on disk.

A model is two files with one stem: ``<stem>.pt``, the network's weights (a plain ``state_dict``
of tensors, loaded with ``torch.load(..., weights_only=True)``, which unpickles no code), and
``<stem>.json``, its card (format ``tocc_env.gnn-policy/1``: the observation layout, the network's
sizes, the action repeat, and how it was trained; ``"head": "relocation"`` for a
:class:`~agents.gnn.RelocationGNN`, with its ``threshold``, ``replan_period`` and ``radius``, in m,
1 where absent). :func:`save_gnn`
writes both atomically; :func:`load_gnn` reads them for any scenario and any team size, as a
:class:`GNNPolicy` or a :class:`RelocationPolicy`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.checkpoints import ModelLoadError, read_card
from agents.gnn import CoverageGNN, RelocationGNN, neighbour_graph
from agents.trained_policy import TrainedPolicy, check_control_period
from tocc_env._io import atomic_write
from tocc_env._validation import finite_float, positive_float
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario

GNN_FORMAT = "tocc_env.gnn-policy/1"


def _run(net: CoverageGNN, block: np.ndarray, sources: np.ndarray, targets: np.ndarray
         ) -> np.ndarray:
    """The network's output for one team's block and graph."""
    # One thread: a team's graph is far too small for torch's thread pool to pay, and on a
    # loaded machine its spinning threads made each call ~100× slower.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            return net(torch.as_tensor(block), torch.as_tensor(sources),
                       torch.as_tensor(targets)).numpy()
    finally:
        torch.set_num_threads(threads)


class GNNPolicy(TrainedPolicy):
    """A decentralized message-passing policy: one network for every robot and any team size.

    ## Protocol
    As every policy (:class:`tocc_env.policy.Policy`): ``name``, ``control_period``, ``reset()``,
    ``__call__(observations) -> actions``, deterministic.

    ## What a robot uses
    Its own observation (the layout of its card, usually with a coarse ``risk_map`` of the whole
    area) and ``rounds`` rounds of messages from the robots it knows as Voronoi neighbours
    (:func:`~agents.gnn.neighbour_graph`): each round a robot sends one vector to its neighbours.
    Nothing else: no positions of robots it does not neighbour, no future density.

    ## Control period
    ``action_repeat × scenario.dt``; the runner holds the action in between. The
    ``centroid_velocity`` entry is measured over that period (:class:`~agents.trained_policy.
    CentroidVelocity`). Robots flagged ``dispatched`` get a zero action (the env flies them).
    """

    def __init__(self, net: CoverageGNN, scenario: Scenario, *, action_repeat: int,
                 name: str = "gnn"):
        super().__init__(scenario, control_period=action_repeat * scenario.dt,
                         layout=net.layout, name=name)
        self.action_repeat = action_repeat
        self.net = net.eval()

    def _act(self, obs: np.ndarray) -> np.ndarray:
        block = obs.astype(np.float32)
        actions = _run(self.net, block, *neighbour_graph(block, self.layout))
        actions[block[:, self.layout.slices["dispatched"].start] > 0.5] = 0.0
        return actions


class RelocationPolicy(TrainedPolicy):
    """A decentralized policy that leaves greedy only to relocate: one robot, to one place.

    ## Description
    Every robot tracks the centroid of its cell greedily, u_i = v_i (C_i − p_i) / max(‖C_i −
    p_i‖, r), except while it flies to a *target* it chose itself. Every ``replan_period`` s a
    :class:`~agents.gnn.RelocationGNN` scores, for each robot, the centres of its risk map's
    blocks (:meth:`~tocc_env.observation.ObservationLayout.map_centres`) by the predicted gain
    in H_t of flying there alone. A robot not in flight whose best score exceeds ``threshold``,
    and is at least every neighbour's that would also leave (one more round of messages), flies
    to that centre at top speed, and tracks greedily again once within ``radius`` of it. The
    target is the robot's own memory: ``reset()`` forgets it.

    This is the shape of what the privileged planner gains on: the best single relocation every
    2 s does as well as its plans of whole teams (see
    :meth:`~baselines.PlannerController.relocation_gains`), and unlike a plan's target the gain
    of each place follows from the state, so a network can learn it.

    ## Protocol
    As every policy (:class:`tocc_env.policy.Policy`); the control period is ``action_repeat ×
    scenario.dt``. Robots flagged ``dispatched`` get a zero action and drop their target.

    ## What a robot uses
    Its own observation (with the ``risk_map`` entry), ``rounds`` rounds of messages from its
    Voronoi neighbours, and one more message with its best score. No future density.
    """

    def __init__(self, net: RelocationGNN, scenario: Scenario, *, action_repeat: int,
                 threshold: float = 0.01, replan_period: float = 2.0, radius: float = 1.0,
                 name: str = "gnn_relocate"):
        super().__init__(scenario, control_period=action_repeat * scenario.dt,
                         layout=net.layout, name=name)
        self.threshold = finite_float(threshold, "threshold")
        self.replan_period = positive_float(replan_period, "replan_period")
        self.radius = positive_float(radius, "radius")
        self.net = net.eval()
        self.scenario = scenario
        self.action_repeat = action_repeat
        self._centres = net.layout.map_centres(scenario.side)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._targets = np.full((self.scenario.n_robots, 2), np.nan)
        self._next = -np.inf

    @property
    def targets(self) -> np.ndarray:
        """(N, 2) the place each robot flies to, in m; NaN for those tracking greedily."""
        return self._targets.copy()

    @property
    def flying(self) -> np.ndarray:
        """(N,) bool: the robots on their way to a target (the rest track greedily)."""
        return ~np.isnan(self._targets[:, 0])

    def gains(self, block: np.ndarray, sources: np.ndarray, targets: np.ndarray,
              positions: np.ndarray, t: float) -> tuple[np.ndarray, bool]:
        """(N, M²) gains of the block's centres as fractions, and whether one choice is made
        for the whole team (here: no, each robot chooses with its neighbours)."""
        return _run(self.net, block, sources, targets).astype(float) / self.net.GAIN_SCALE, False

    def _act(self, obs: np.ndarray) -> np.ndarray:
        sc, slices = self.scenario, self.layout.slices
        p = obs[:, slices["position"]].astype(float) * sc.side
        offset = obs[:, slices["centroid_offset"]].astype(float) * sc.side
        away = obs[:, slices["dispatched"].start] > 0.5
        t = float(obs[0, slices["elapsed"].start]) * sc.horizon
        self._targets[away] = np.nan
        if t >= self._next - 1e-9:
            self._next = t + self.replan_period
            self._choose(obs.astype(np.float32), p, t, away)
        to_target = self._targets - p
        self._targets[np.hypot(to_target[:, 0], to_target[:, 1]) <= self.radius] = np.nan
        goal = np.where(np.isnan(self._targets), offset, to_target)
        actions = goal / np.maximum(np.hypot(goal[:, 0], goal[:, 1]), self.radius)[:, None]
        actions[away] = 0.0
        return actions

    def _choose(self, block: np.ndarray, p: np.ndarray, t: float, away: np.ndarray) -> None:
        sources, targets = neighbour_graph(block, self.layout)
        gains, team = self.gains(block, sources, targets, p, t)
        points = p[:, None, :] + self._centres[None]
        side = self.scenario.side
        inside = ((points >= 0.0) & (points <= side)).all(-1) & ~np.isnan(gains)
        gains = np.where(inside, gains, -np.inf)
        pick = gains.argmax(axis=1)
        best = gains[np.arange(len(p)), pick]
        leave = (best > self.threshold) & ~self.flying & ~away
        if team:
            leave &= best >= best[leave].max(initial=-np.inf)
        else:
            rival = np.full(len(p), -np.inf)
            np.maximum.at(rival, targets, np.where(leave[sources], best[sources], -np.inf))
            leave &= best >= rival
        self._targets[leave] = points[leave, pick[leave]]


def save_gnn(net: CoverageGNN, path: str | Path, *, action_repeat: int,
             extra: dict[str, Any] | None = None) -> Path:
    """Write ``<stem>.pt`` and ``<stem>.json`` (each atomically); returns the ``.pt`` path.
    ``extra`` joins the card (a relocation model's ``threshold``, ``replan_period`` and
    ``radius`` go there)."""
    path = Path(path).with_suffix(".pt")
    path.parent.mkdir(parents=True, exist_ok=True)
    lay = net.layout
    card = {"format": GNN_FORMAT, "name": path.stem, "n_neighbors": lay.n_neighbors,
            "risk_patch": lay.patch, "risk_map": lay.risk_map,
            **({"risk_rate": True} if lay.risk_rate else {}), "hidden": net.hidden,
            "rounds": net.rounds, "greedy_radius": net.greedy_radius, "inputs": net.inputs,
            "action_repeat": action_repeat, **(extra or {})}
    if isinstance(net, RelocationGNN):
        card = {**card, "head": "relocation", "greedy_radius": None}
    with atomic_write(path, "wb") as fh:
        torch.save(net.state_dict(), fh)
    with atomic_write(path.with_suffix(".json")) as fh:
        fh.write(json.dumps(card, indent=1) + "\n")
    return path


def read_gnn(path: str | Path) -> tuple[CoverageGNN, dict[str, Any]]:
    """The network and card of ``<stem>.pt`` / ``<stem>.json``."""
    path = Path(path).with_suffix(".pt")
    card = read_card(path, GNN_FORMAT, "tocc imitate")
    try:
        weights = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 (torch raises anything from zipfile and pickle)
        raise ModelLoadError(f"could not load model {path}: {type(exc).__name__}: {exc}") from None
    try:
        layout = ObservationLayout(n_neighbors=int(card["n_neighbors"]),
                                   patch=int(card["risk_patch"]), risk_map=int(card["risk_map"]),
                                   risk_rate=bool(card.get("risk_rate", False)))
        radius = card.get("greedy_radius")
        head = card.get("head", "action")
        if head == "relocation":
            net = RelocationGNN(layout, hidden=int(card["hidden"]), rounds=int(card["rounds"]),
                                inputs=str(card.get("inputs", "local")))
        elif head == "action":
            net = CoverageGNN(layout, hidden=int(card["hidden"]), rounds=int(card["rounds"]),
                              greedy_radius=None if radius is None else float(radius),
                              inputs=str(card.get("inputs", "side")))
        else:
            raise ValueError(f"unknown head {head!r} (known: 'action', 'relocation')")
        net.load_state_dict(weights)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ModelLoadError(f"model {path} does not fit its card {path.with_suffix('.json')}: "
                             f"{type(exc).__name__}: {exc}") from None
    return net, card


def relocation_rule(card: dict[str, Any]) -> dict[str, float]:
    """A relocation card's decision rule, as :class:`RelocationPolicy` takes it: ``threshold``,
    ``replan_period`` and ``radius`` (m, 1 where the card has none)."""
    return {"threshold": float(card["threshold"]), "replan_period": float(card["replan_period"]),
            "radius": float(card.get("radius", 1.0))}


def load_gnn(path: str | Path, scenario: Scenario) -> GNNPolicy | RelocationPolicy:
    """The policy of a saved model for ``scenario`` (any number of robots).

    Raises :class:`~agents.checkpoints.ModelLoadError` for missing or corrupt files and
    ``ValueError`` for a scenario the model cannot act in (unicycles, range-limited robots)."""
    net, card = read_gnn(path)
    if scenario.dynamics == "unicycle" or scenario.range_limited:
        raise ValueError(f"model {path} was trained on point robots that see and hear "
                         "everything: it takes no unicycle or range-limited scenario yet")
    repeat = int(card.get("action_repeat", 1))
    check_control_period(repeat * scenario.dt, scenario, f"model {path}")
    name = str(card.get("name", path))
    if isinstance(net, RelocationGNN):
        if scenario.geodesic:
            raise ValueError(f"model {path} flies its robots straight to their targets: it "
                             "takes no scenario with obstacles or a non-convex area yet")
        return RelocationPolicy(net, scenario, action_repeat=repeat, **relocation_rule(card),
                                name=name)
    return GNNPolicy(net, scenario, action_repeat=repeat, name=name)
