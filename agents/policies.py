"""Trained SB3 agents behind the policy protocol of :mod:`tocc_env.policy`.

:func:`load_policy` loads a shipped model by name (``agents/models/<name>.zip`` with its card
``<name>.json``, or a message-passing agent's ``<name>.pt`` with its card, see
:mod:`agents.gnn_policy`); :func:`list_models` names them. A model saved by ``tocc train`` elsewhere loads
from an explicit path only with ``trust_path=True``: an SB3 ``.zip`` carries pickled Python objects,
and unpickling a file runs whatever code its author put in it. Needs the ``rl`` extra
(stable-baselines3, torch): importing this module without it raises ``ImportError``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO, SAC

from agents import checkpoints
from agents.checkpoints import ModelLoadError
from agents.trained_policy import TrainedPolicy, check_control_period
from tocc_env.observation import ObservationLayout
from tocc_env.parallel_env import resolve_scenario
from tocc_env.scenario import Scenario

MODELS_DIR = Path(__file__).resolve().parent / "models"
CARD_FORMAT = "tocc_env.sb3-policy/1"


class SB3Policy(TrainedPolicy):
    """A trained shared SB3 policy acting for every robot from its own local observation.

    ## Protocol
    Same as the baselines (:class:`tocc_env.policy.Policy`): ``name``, ``control_period``,
    ``reset()``, ``__call__(observations) -> actions``. Actions are deterministic (the policy mean,
    clipped to [−1, 1]).

    ## Control period
    ``action_repeat × scenario.dt``: the agent was trained acting every ``action_repeat`` control
    steps (``frame_skip``), so it acts that often whatever the env's step; the runner holds its
    action in between.

    ## Observations
    The env's default :class:`~tocc_env.observation.ObservationLayout` (``n_neighbors`` and
    ``risk_patch`` as in training). The ``centroid_velocity`` entry is recomputed from the
    centroids seen at the policy's own previous call: the env differences over its step, which is
    shorter than the agent's control period when the env does not skip frames, and a
    one-step difference of a grid centroid is noisy. With the training env's frame_skip the two are
    the same number. The VecNormalize observation statistics saved in the card are then applied.
    """

    def __init__(self, policy: Any, scenario: Scenario, *, action_repeat: int,
                 normalization: dict[str, Any] | None, layout: ObservationLayout,
                 name: str = "ppo_shared"):
        super().__init__(scenario, control_period=action_repeat * scenario.dt, layout=layout,
                         name=name)
        self.action_repeat = action_repeat
        self._policy = policy
        if normalization is None:
            self._mean, self._std, self._clip = None, None, np.inf
        else:
            self._mean = np.asarray(normalization["mean"], dtype=np.float64)
            self._std = np.sqrt(np.asarray(normalization["var"], dtype=np.float64)
                                + float(normalization["epsilon"]))
            self._clip = float(normalization["clip_obs"])

    def _act(self, obs: np.ndarray) -> np.ndarray:
        if self._mean is not None:
            obs = np.clip((obs - self._mean) / self._std, -self._clip, self._clip)
        actions, _ = self._policy.predict(obs.astype(np.float32), deterministic=True)
        return actions


def list_models() -> list[str]:
    """Names of the shipped models (those with both ``<name>.zip`` or ``<name>.pt`` and
    ``<name>.json``)."""
    return sorted(p.stem for p in (*MODELS_DIR.glob("*.zip"), *MODELS_DIR.glob("*.pt"))
                  if p.with_suffix(".json").is_file())


def normalization_card(vec_normalize: Any) -> dict[str, Any] | None:
    """The observation statistics of an SB3 ``VecNormalize`` as plain JSON data (None if it does
    not normalize observations)."""
    if vec_normalize is None or not vec_normalize.norm_obs:
        return None
    rms = vec_normalize.obs_rms
    return {"mean": rms.mean.tolist(), "var": rms.var.tolist(), "count": float(rms.count),
            "clip_obs": float(vec_normalize.clip_obs), "epsilon": float(vec_normalize.epsilon)}


def read_card(path: str | Path) -> dict[str, Any]:
    """The JSON card beside a model ``.zip`` (same stem), checked for its format."""
    return checkpoints.read_card(Path(path).with_suffix(".zip"), CARD_FORMAT, "tocc train")


def load_policy(name_or_path: str | Path, scenario: str | Scenario = "paper", *,
                trust_path: bool = False) -> TrainedPolicy:
    """A trained agent as a policy for ``scenario`` (a preset name or a :class:`Scenario`).

    ``name_or_path`` is a shipped model's name (see :func:`list_models`), or — only with
    ``trust_path=True`` — the path of a ``.zip`` written by ``tocc train`` with its ``.json`` card
    beside it. **Loading a path runs code from that file** (SB3 unpickles objects stored in the
    zip): pass ``trust_path=True`` only for files you made or trust. Raises ``FileNotFoundError``
    for an unknown name or missing file, ``ModelLoadError`` for a corrupt file or a model whose
    observations do not fit the scenario, ``PermissionError`` for a path without ``trust_path``.
    """
    sc = resolve_scenario(scenario, {})
    if not isinstance(sc, Scenario):
        raise TypeError("load_policy needs one concrete scenario, not a randomized family: a "
                        "policy is built for the world it runs in")
    path = _model_path(name_or_path, trust_path)
    if path.suffix == ".pt":
        from agents.gnn_policy import load_gnn
        return load_gnn(path, sc)
    card = read_card(path)
    algo = _algorithm(card.get("algo", "ppo"))
    layout = ObservationLayout(n_neighbors=int(card.get("n_neighbors", 4)),
                               patch=int(card.get("risk_patch", 0)))
    try:
        # The schedules are replaced so that loading for inference unpickles no callables.
        model = algo.load(path, device="cpu", custom_objects={
            "learning_rate": 0.0, "lr_schedule": _zero, "clip_range": _zero})
    except Exception as exc:  # noqa: BLE001 (SB3 raises anything from zipfile, torch, pickle)
        raise ModelLoadError(f"could not load model {path}: {type(exc).__name__}: {exc}") from None
    shape = model.observation_space.shape
    if shape != (layout.size,):
        raise ModelLoadError(f"model {path} expects observations of shape {shape}, its card says "
                             f"({layout.size},)")
    repeat = int(card.get("action_repeat", 1))
    period = repeat * sc.dt
    check_control_period(period, sc, f"model {path}")
    return SB3Policy(model.policy, sc, action_repeat=repeat, normalization=card.get("normalization"),
                     layout=layout, name=str(card.get("name", path.stem)))


def _model_path(name_or_path: str | Path, trust_path: bool) -> Path:
    name = str(name_or_path)
    if isinstance(name_or_path, str) and name in list_models():
        shipped = MODELS_DIR / f"{name}.pt"
        return shipped if shipped.is_file() else MODELS_DIR / f"{name}.zip"
    looks_like_path = (isinstance(name_or_path, Path) or "/" in name
                       or name.endswith((".zip", ".pt")))
    if not looks_like_path:
        raise FileNotFoundError(f"no shipped model named {name!r}; available: {list_models()} "
                                f"(a file elsewhere needs its path and trust_path=True)")
    if not trust_path:
        raise PermissionError(f"refusing to load {name}: an SB3 model file holds pickled objects "
                              f"and loading it runs code from it; pass trust_path=True if you "
                              f"trust this file")
    path = Path(name_or_path)
    path = path if path.suffix in (".zip", ".pt") else path.with_suffix(".zip")
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    return path


def _algorithm(algo: str) -> type[PPO | SAC]:
    algos = {"ppo": PPO, "sac": SAC}
    if algo not in algos:
        raise ModelLoadError(f"unknown algorithm {algo!r} in model card; known: {sorted(algos)}")
    return algos[algo]


def _zero(_: float) -> float:
    return 0.0
