"""Trained policies from checkpoint files made elsewhere, behind the one policy protocol.

``tocc benchmark --policies greedy PATH …`` and scripts load a checkpoint by its path with
:func:`load_checkpoint`. Every format here can run code when it is loaded (SB3 zips, torch files,
BenchMARL's ``config.pkl`` and RLlib's state files unpickle Python objects), so a path loads only
with ``trust=True``: the benchmark's ``--trust-checkpoints`` flag. :func:`fingerprint` hashes a
checkpoint's files, so a benchmark row computed with one checkpoint is never reused for another.

Formats, told apart by what is on disk:

- an SB3 ``.zip`` written by ``tocc train`` with its ``.json`` card beside it
  (:func:`agents.policies.load_policy`; the ``rl`` extra);
- a message-passing agent's ``.pt`` written by ``tocc imitate`` with its ``.json`` card beside
  it (:func:`agents.gnn_policy.load_gnn`; the ``rl`` extra);
- a BenchMARL experiment folder (``config.pkl`` and ``checkpoints/checkpoint_<frames>.pt``: its
  latest checkpoint), or one ``.pt`` file in its ``checkpoints/``
  (:func:`agents.benchmarl.policy.load_benchmarl`; the ``benchmarl`` extra);
- an RLlib checkpoint folder (``rllib_checkpoint.json`` at its top, as ``tocc train-rllib``
  writes) (:func:`agents.rllib_policy.load_rllib`; the ``distributed`` extra).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from tocc_env.policy import Policy
from tocc_env.scenario import Scenario

FORMATS = ("an SB3 .zip written by 'tocc train' (with its .json card beside it)",
           "a GNN agent's .pt written by 'tocc imitate' (with its .json card beside it)",
           ("a BenchMARL experiment folder (config.pkl, checkpoints/checkpoint_*.pt) or a .pt "
            "file in its checkpoints/"),
           "an RLlib checkpoint folder (rllib_checkpoint.json at its top)")


class ModelLoadError(RuntimeError):
    """A model file or its card is missing, corrupt, or does not fit the scenario."""


def read_card(path: str | Path, fmt: str, made_by: str) -> dict[str, Any]:
    """The JSON card beside a model file ``path`` (same stem), checked to be of format ``fmt``;
    ``made_by`` names the command that writes such cards (for the message when it is missing)."""
    path = Path(path)
    card_path = path.with_suffix(".json")
    try:
        card = json.loads(card_path.read_text())
    except FileNotFoundError:
        raise ModelLoadError(f"model card {card_path} is missing (every model {path.suffix} needs "
                             f"its .json card from `{made_by}`)") from None
    except (OSError, ValueError) as exc:
        raise ModelLoadError(f"model card {card_path} is unreadable: {exc}") from None
    if not isinstance(card, dict) or card.get("format") != fmt:
        raise ModelLoadError(f"{card_path} is not a {fmt} model card")
    return card


def is_checkpoint(name: str) -> bool:
    """Whether a benchmark policy name is a checkpoint path (an existing file or folder)."""
    return Path(name).exists()


def checkpoint_files(path: str | Path) -> list[Path]:
    """The files a checkpoint is made of: a folder's files, or a file with the files it needs
    beside it (an SB3 zip's card, a BenchMARL ``.pt``'s ``config.pkl``)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"checkpoint {p} does not exist")
    if p.is_dir():
        return sorted(f for f in p.rglob("*") if f.is_file())
    card = p.with_suffix(".json")
    if p.suffix == ".zip" or (p.suffix == ".pt" and card.is_file()):   # tocc train / imitate
        companions = [card]
    elif p.suffix == ".pt":                                            # BenchMARL
        companions = [p.parent.parent / "config.pkl"]
    else:
        companions = []
    return [f for f in companions if f.is_file()] + [p]


def fingerprint(path: str | Path) -> str:
    """A hash of every file of the checkpoint at ``path`` (:func:`checkpoint_files`)."""
    p = Path(path)
    root = p if p.is_dir() else p.parent.parent if p.suffix == ".pt" else p.parent
    digest = hashlib.sha256()
    for f in checkpoint_files(p):
        digest.update(str(f.relative_to(root)).encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:12]


def load_checkpoint(path: str | Path, scenario: Scenario, *, trust: bool = False) -> Policy:
    """The policy stored at ``path``, built for ``scenario``.

    Raises ``PermissionError`` without ``trust=True`` (loading runs code from the file),
    ``FileNotFoundError`` for a missing path, ``ValueError`` for a path in none of the known
    formats (the message lists them), :class:`ModelLoadError` for a checkpoint of a known format
    that is corrupt or does not fit the scenario, and ``ImportError`` naming the extra to install
    when its format's library is missing.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"checkpoint {p} does not exist")
    if not trust:
        raise PermissionError(f"refusing to load checkpoint {p}: loading it can run code stored "
                              f"in it; pass trust=True (tocc benchmark --trust-checkpoints) if "
                              f"you trust this file")
    if p.is_file() and (p.suffix == ".zip" or (p.suffix == ".pt"
                                               and p.with_suffix(".json").is_file())):
        from agents.policies import load_policy
        return load_policy(p, scenario, trust_path=True)
    from agents.benchmarl.policy import is_benchmarl_checkpoint, load_benchmarl
    if is_benchmarl_checkpoint(p):
        return load_benchmarl(p, scenario)
    from agents.rllib_policy import is_rllib_checkpoint, load_rllib
    if is_rllib_checkpoint(p):
        return load_rllib(p, scenario)
    raise ValueError(f"{p} is not a checkpoint of a known format; known: " + "; ".join(FORMATS))
