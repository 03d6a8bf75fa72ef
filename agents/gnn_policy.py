"""The message-passing agent behind the policy protocol, and its files on disk.

A model is two files with one stem: ``<stem>.pt``, the network's weights (a plain ``state_dict``
of tensors, loaded with ``torch.load(..., weights_only=True)``, which unpickles no code), and
``<stem>.json``, its card (format ``tocc_env.gnn-policy/1``: the observation layout, the network's
sizes, the action repeat, and how it was trained). :func:`save_gnn` writes both atomically;
:func:`load_gnn` reads them for any scenario and any team size.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.checkpoints import ModelLoadError, read_card
from agents.gnn import CoverageGNN, neighbour_graph
from agents.trained_policy import TrainedPolicy, check_control_period
from tocc_env._io import atomic_write
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario

GNN_FORMAT = "tocc_env.gnn-policy/1"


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
        sources, targets = neighbour_graph(block, self.layout)
        # One thread: a team's graph is far too small for torch's thread pool to pay, and on a
        # loaded machine its spinning threads made each call ~100× slower.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.no_grad():
                actions = self.net(torch.as_tensor(block), torch.as_tensor(sources),
                                   torch.as_tensor(targets)).numpy()
        finally:
            torch.set_num_threads(threads)
        actions[block[:, self.layout.slices["dispatched"].start] > 0.5] = 0.0
        return actions


def save_gnn(net: CoverageGNN, path: str | Path, *, action_repeat: int,
             extra: dict[str, Any] | None = None) -> Path:
    """Write ``<stem>.pt`` and ``<stem>.json`` (each atomically); returns the ``.pt`` path."""
    path = Path(path).with_suffix(".pt")
    path.parent.mkdir(parents=True, exist_ok=True)
    lay = net.layout
    card = {"format": GNN_FORMAT, "name": path.stem, "n_neighbors": lay.n_neighbors,
            "risk_patch": lay.patch, "risk_map": lay.risk_map, "hidden": net.hidden,
            "rounds": net.rounds, "greedy_radius": net.greedy_radius, "inputs": net.inputs,
            "action_repeat": action_repeat, **(extra or {})}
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
                                   patch=int(card["risk_patch"]), risk_map=int(card["risk_map"]))
        radius = card.get("greedy_radius")
        net = CoverageGNN(layout, hidden=int(card["hidden"]), rounds=int(card["rounds"]),
                          greedy_radius=None if radius is None else float(radius),
                          inputs=str(card.get("inputs", "side")))
        net.load_state_dict(weights)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ModelLoadError(f"model {path} does not fit its card {path.with_suffix('.json')}: "
                             f"{type(exc).__name__}: {exc}") from None
    return net, card


def load_gnn(path: str | Path, scenario: Scenario) -> GNNPolicy:
    """The policy of a saved model for ``scenario`` (any number of robots).

    Raises :class:`~agents.checkpoints.ModelLoadError` for missing or corrupt files and
    ``ValueError`` for a scenario the model cannot act in (unicycles, range-limited robots)."""
    net, card = read_gnn(path)
    if scenario.dynamics == "unicycle" or scenario.range_limited:
        raise ValueError(f"model {path} was trained on point robots that see and hear "
                         "everything: it takes no unicycle or range-limited scenario yet")
    repeat = int(card.get("action_repeat", 1))
    check_control_period(repeat * scenario.dt, scenario, f"model {path}")
    return GNNPolicy(net, scenario, action_repeat=repeat, name=str(card.get("name", path)))
