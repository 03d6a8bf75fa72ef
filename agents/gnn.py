"""A message-passing network over the Voronoi-neighbour graph: one model for any team size.

:func:`neighbour_graph` recovers, from the team's observation block alone, who hears whom: each
robot's observation lists its K nearest Voronoi neighbours by their offsets, and an offset added
to the robot's own position lands on that neighbour's position. :class:`CoverageGNN` maps the
block and that graph to actions. Every layer is applied node by node or edge by edge and the
messages are pooled by mean and max, so relabelling the robots relabels the actions and nothing
else, and no weight depends on the number of robots.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from torch import nn

from tocc_env.observation import ObservationLayout

# Offsets and positions are float32 fractions of the side: a recovered neighbour lies within a
# few ulps of a robot's position, two robots never that close (they would share every cell).
_MATCH = 1e-5
# How CoverageGNN reads an observation (see its doc), and the least share it takes the log of.
INPUTS = ("side", "local")
_EMPTY = 1e-9


def neighbour_graph(obs: np.ndarray, layout: ObservationLayout) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (sources, targets), int64, of the team's observation block (N, D).

    Robot j → robot i when i lists j among its Voronoi neighbours, or j lists i: a robot can
    message every robot it knows of, so the graph is symmetric. Edges are sorted by (target,
    source), so the same team gives the same graph whatever the order it came in.
    """
    s = layout.slices
    n = len(obs)
    if n < 2 or layout.n_neighbors == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    pos = obs[:, s["position"]].astype(np.float64)
    nb = obs[:, s["neighbors"]].reshape(n, layout.n_neighbors, 4).astype(np.float64)
    spots = pos[:, None, :] + nb[..., 0:2]                                # (N, K, 2)
    gaps = np.linalg.norm(spots[:, :, None, :] - pos[None, None, :, :], axis=-1)   # (N, K, N)
    who = gaps.argmin(axis=-1)
    found = (nb[..., 3] > 0.5) & (np.take_along_axis(gaps, who[..., None], -1)[..., 0] < _MATCH)
    hears = np.zeros((n, n), dtype=bool)
    rows = np.broadcast_to(np.arange(n)[:, None], who.shape)
    hears[rows[found], who[found]] = True
    hears |= hears.T
    np.fill_diagonal(hears, False)
    targets, sources = np.nonzero(hears)
    return sources.astype(np.int64), targets.astype(np.int64)


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.SiLU()]
    return nn.Sequential(*layers[:-1])


class CoverageGNN(nn.Module):
    """Observation block (N, D) and neighbour graph → actions (N, 2).

    A node encoder (an MLP of the standardized observation), ``rounds`` rounds of message
    passing — the message j → i is an MLP of (h_i, h_j, the offset p_j − p_i / side, its length,
    the speed ratio v_j / v_i); robot i pools its messages by mean and by max and adds an MLP of
    (h_i, mean, max) to h_i — then an action head.

    ``inputs`` says how the observation is read. ``"side"``: as the env gives it, lengths as
    fractions of the side and risk as shares of the team's total, which shrink as the team grows
    (offsets as 1/√N, shares as 1/N), so a team larger than any in training feeds values the
    network never saw. ``"local"``: each robot measures lengths in its own local length ℓ_i, the
    mean distance to the neighbours it lists (the side for a robot with none): the centroid and
    neighbour offsets are divided by ℓ_i, and the mass and cost shares become
    log(share) − 2 log ℓ_i, the own cell's risk per area of that scale (both shares go as ℓ²
    when the team grows). The edges' offsets are divided by the receiver's ℓ_i too.

    With ``greedy_radius`` r (a fraction of the side) the head is a *correction* of the greedy
    action (C_i − p_i) / max(‖C_i − p_i‖, r), the local optimum's tracker, by up to ±2 per
    component: the network only has to learn where the planner leaves a basin, not how to track
    one. Without it (``None``) the head's tanh is the action.
    """

    def __init__(self, layout: ObservationLayout, *, hidden: int = 64, rounds: int = 2,
                 greedy_radius: float | None = None, inputs: str = "side"):
        super().__init__()
        if inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
        self.layout = layout
        self.hidden, self.rounds, self.greedy_radius = hidden, rounds, greedy_radius
        self.inputs = inputs
        d = layout.size
        self.register_buffer("mean", torch.zeros(d))
        self.register_buffer("std", torch.ones(d))
        self.encode = _mlp([d, hidden, hidden])
        self.messages = nn.ModuleList(_mlp([2 * hidden + 4, hidden, hidden]) for _ in range(rounds))
        self.updates = nn.ModuleList(_mlp([3 * hidden, hidden, hidden]) for _ in range(rounds))
        self.head = _mlp([hidden, hidden, 2])
        s = layout.slices
        self._position, self._speed, self._offset = (s["position"], s["speed"],
                                                     s["centroid_offset"])
        self._neighbors, self._shares = s["neighbors"], slice(s["mass_share"].start,
                                                              s["cost_share"].stop)

    def read(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoder's input (N, D) before standardization, and each robot's length unit (N,)
        for the edges: the observation and ones with ``inputs="side"`` (see the class doc)."""
        if self.inputs == "side":
            return obs, torch.ones(len(obs), dtype=obs.dtype)
        n = len(obs)
        nb = obs[:, self._neighbors].reshape(n, self.layout.n_neighbors, 4)
        present = nb[..., 3]
        count = present.sum(1)
        ell = torch.where(count > 0, (nb[..., :2].norm(dim=-1) * present).sum(1)
                          / count.clamp_min(1.0), torch.ones_like(count))
        x = obs.clone()
        x[:, self._offset] = obs[:, self._offset] / ell[:, None]
        x[:, self._neighbors] = torch.cat([nb[..., :2] / ell[:, None, None], nb[..., 2:]],
                                          dim=-1).reshape(n, -1)
        # Shares are ≥ 0; an empty cell reads as a very low but finite log.
        x[:, self._shares] = (obs[:, self._shares].clamp_min(_EMPTY).log()
                              - 2.0 * ell.log()[:, None])
        return x, ell

    def standardize_with(self, obs: np.ndarray) -> None:
        """Fix the input standardization to the statistics of observations (…, D)."""
        flat, _ = self.read(torch.as_tensor(obs.reshape(-1, obs.shape[-1]), dtype=torch.float32))
        self.mean.copy_(flat.mean(0))
        self.std.copy_(flat.std(0).clamp_min(1e-3))

    def forward(self, obs: torch.Tensor, sources: torch.Tensor, targets: torch.Tensor
                ) -> torch.Tensor:
        h = self.embed(obs, sources, targets)
        if self.greedy_radius is None:
            return torch.tanh(self.head(h))
        offset = obs[:, self._offset]
        reach = offset.norm(dim=1, keepdim=True).clamp_min(self.greedy_radius)
        return offset / reach + 2.0 * torch.tanh(self.head(h))

    def loss(self, output: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """What ``tocc imitate`` fits: the mean squared error to the planner's actions."""
        return nn.functional.mse_loss(output, labels)

    def embed(self, obs: torch.Tensor, sources: torch.Tensor, targets: torch.Tensor
              ) -> torch.Tensor:
        """(N, hidden) node states after the encoder and the rounds of messages."""
        x, ell = self.read(obs)
        h = self.encode((x - self.mean) / self.std)
        pos, speed = obs[:, self._position], obs[:, self._speed]
        offset = (pos[sources] - pos[targets]) / ell[targets, None]
        edge = torch.cat([offset, offset.norm(dim=1, keepdim=True),
                          speed[sources] / speed[targets].clamp_min(1e-6)], dim=1)
        count = torch.zeros(len(obs), 1).index_add_(0, targets, torch.ones(len(targets), 1))
        for message, update in zip(self.messages, self.updates):
            m = message(torch.cat([h[targets], h[sources], edge], dim=1))
            mean = torch.zeros_like(h).index_add_(0, targets, m) / count.clamp_min(1.0)
            # Robots with no neighbour keep a zero max (include_self with zeros would clip it).
            top = torch.zeros_like(h).scatter_reduce_(0, targets[:, None].expand_as(m), m, "amax",
                                                      include_self=False)
            h = h + update(torch.cat([h, mean, top], dim=1))
        return h


class RelocationGNN(CoverageGNN):
    """Observation block (N, D) and neighbour graph → (N, M²) predicted relocation gains.

    The body of :class:`CoverageGNN` (``inputs`` as there); the head scores, for each robot, the
    M² centres of its ``risk_map`` blocks (:meth:`~tocc_env.observation.ObservationLayout.
    map_centres`): the predicted relative gain in H_t of flying there alone, the rest of the team
    greedy, in percent (×``GAIN_SCALE``). It is fitted to the planner's
    :meth:`~baselines.PlannerController.relocation_gains`, which are a function of the state
    (not of which of many alike plans a search drew), so unlike a target they can be learned;
    :class:`~agents.gnn_policy.RelocationPolicy` acts on them.
    """

    GAIN_SCALE = 100.0
    # Gains below this are all "stay": clipped there, so the fit spends itself near the top.
    # The few places worth flying to weigh 1 + TOP_WEIGHT times more; at 10 the fit was biased
    # upward where the gain is uncertain, and small teams flew on predicted gains of +1-3 %
    # that were -2 to -23 % (refitted on the same data at 1: 1.017 -> 1.000x greedy held out).
    FLOOR = -0.05
    TOP_WEIGHT = 1.0

    def __init__(self, layout: ObservationLayout, *, hidden: int = 64, rounds: int = 2,
                 inputs: str = "local"):
        if not layout.risk_map:
            raise ValueError("RelocationGNN scores the blocks of the risk map: its layout "
                             "needs risk_map > 0")
        super().__init__(layout, hidden=hidden, rounds=rounds, greedy_radius=None, inputs=inputs)
        self.head = _mlp([hidden, hidden, layout.risk_map ** 2])

    def forward(self, obs: torch.Tensor, sources: torch.Tensor, targets: torch.Tensor
                ) -> torch.Tensor:
        return self.head(self.embed(obs, sources, targets))

    def loss(self, output: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Weighted squared error to the gains (NaN: a centre outside the area, not scored),
        clipped below at ``FLOOR``, the positive ones 1 + ``TOP_WEIGHT`` times heavier."""
        valid = ~torch.isnan(labels)
        y = torch.nan_to_num(labels, nan=self.FLOOR).clamp_min(self.FLOOR) * self.GAIN_SCALE
        w = valid.to(output.dtype) * (1.0 + self.TOP_WEIGHT * (y > 0).to(output.dtype))
        return (w * (output - y) ** 2).sum() / w.sum().clamp_min(1.0)
