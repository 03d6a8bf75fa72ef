"""The three packaged maps after 30 s of the fixed-time controller (robust mode): the geodesic
cells bend round racks, buildings and the coastline.

    python examples/maps.py [--out docs/figures/maps.png] [--horizon 30] [--seed 1000]

Prints each map's H_t at the start and at the end, and the least distance from a robot to a
wall, and writes one frame per map side by side.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import shapely
from PIL import Image

import tocc_env
from baselines import make_policy
from tocc_env.maps import MAPS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/figures/maps.png")
    ap.add_argument("--horizon", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--size", type=int, default=420, help="pixels per frame")
    args = ap.parse_args()
    frames = []
    for name in MAPS:
        env = tocc_env.parallel_env(name, horizon=args.horizon, render_mode="rgb_array")
        policy = make_policy("fixed_time", env.scenario)
        obs, _ = env.reset(seed=args.seed)
        start = env.sim.time_cost
        walls = env.scenario.free_space.shape.boundary
        nearest = np.inf
        while env.agents:
            obs, *_ = env.step(policy(obs))
            nearest = min(nearest, float(shapely.distance(walls, shapely.points(
                env.sim.positions)).min()))
        print(f"{name:10s} H_t {start:9.0f} → {env.sim.time_cost:9.0f}   least distance to a "
              f"wall {nearest:.3f} m")
        frames.append(env.sim.frame(args.size))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(frames, axis=1)).save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
