"""Atomic, ``weights_only``-loadable checkpoints of a meta-optimised (or fixed-alpha) run."""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import random
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchrl_bv.files import BackgroundWriter, atomic_write
from torchrl_bv.trainers.errors import CheckpointError

__all__ = [
    "CHECKPOINT_FORMAT",
    "get_rng_state",
    "load_checkpoint",
    "run_fingerprint",
    "save_checkpoint",
    "set_rng_state",
]

CHECKPOINT_FORMAT = 1


def get_rng_state() -> dict[str, Any]:
    """The global RNG states of torch (CPU and CUDA), numpy and Python, as plain data."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restores what :func:`get_rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np_state = state["numpy"]
    np.random.set_state(
        (
            np_state["name"],
            np_state["keys"].numpy().astype(np.uint32),
            np_state["pos"],
            np_state["has_gauss"],
            np_state["cached_gaussian"],
        )
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def run_fingerprint(trainer: Any, config: Mapping[str, Any] | None = None) -> dict[str, str]:
    """What a checkpoint must agree on to be resumed: trainer, optimiser, model, config...

    Args:
        trainer: a :class:`~torchrl_bv.meta.TwinMetaOptimizer` or
            :class:`~torchrl_bv.meta.FixedAlphaTrainer`.
        config: the run's configuration (e.g. the recipe); only JSON-serialisable content
            matters. Leave out what may change on resume, such as the number of epochs.

    Returns:
        Component name -> short hash (or description); compared one by one on resume so
        that the error names what differs.

    Examples:
        >>> from torchrl_bv.meta import FixedAlphaTrainer
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import MeanNLLLoss
        >>> trainer = FixedAlphaTrainer(MeanNLLLoss(GaussianWorldModel(2, 1, hidden_sizes=(4,))))
        >>> sorted(run_fingerprint(trainer, {"env": "lunar_lander"}))
        ['config', 'loss', 'model', 'optimizer', 'policy', 'trainer']
        >>> run_fingerprint(trainer)["optimizer"]
        'torchrl_bv.optim.tadam.TAdam'
    """
    model: nn.Module = trainer.world_model
    optimizer = trainer.optimizer
    shapes = [(name, tuple(t.shape)) for name, t in model.state_dict().items()]
    policy = getattr(trainer, "policy", None)
    policy_desc = "none"
    if policy is not None:
        policy_desc = json.dumps(
            {
                "names": list(policy.names),
                "low": policy.low.tolist(),
                "high": policy.high.tolist(),
                "shapes": [(n, tuple(t.shape)) for n, t in policy.state_dict().items()],
            }
        )

    def digest(obj: Any) -> str:
        text = obj if isinstance(obj, str) else json.dumps(obj, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    return {
        "trainer": f"{type(trainer).__name__}/{getattr(trainer, 'vectorize', 'single')}",
        "optimizer": f"{type(optimizer).__module__}.{type(optimizer).__qualname__}",
        "loss": type(trainer.loss_module).__name__,
        "model": f"{type(model).__name__}:{digest(shapes)}",
        "policy": digest(policy_desc),
        "config": digest(dict(config) if config is not None else {}),
    }


def save_checkpoint(
    path: str | os.PathLike,
    payload: Mapping[str, Any],
    *,
    writer: BackgroundWriter | None = None,
) -> Path:
    """Writes ``payload`` to ``path`` atomically (temporary file in the same folder, then rename).

    The checkpoint is serialised in memory first (a snapshot: training may go on changing
    the tensors of ``payload`` once this returns), so a failing write (disk full) is an
    :class:`OSError` naming ``path`` with its reason. A crash or an error while writing
    leaves the previous checkpoint intact and removes the temporary file.

    Args:
        path: the checkpoint file.
        payload: what to store (tensors, numbers, strings and containers).

    Keyword Args:
        writer: write (and ``fsync``) in this :class:`~torchrl_bv.files.BackgroundWriter`'s
            thread instead of waiting for the disk; the checkpoint is then on disk once
            ``writer.wait()`` returns, and a write error is raised there.
    """
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, **payload}, buffer)
    if writer is not None:
        writer.submit(path, buffer.getbuffer())
        return Path(path)
    return atomic_write(path, lambda f: f.write(buffer.getbuffer()))


def load_checkpoint(
    path: str | os.PathLike,
    *,
    fingerprint: Mapping[str, str] | None = None,
    required: Sequence[str] = (),
) -> dict[str, Any]:
    """Loads a checkpoint with ``torch.load(weights_only=True)`` and checks its fingerprint.

    Args:
        path: the checkpoint file.
        fingerprint: what :func:`run_fingerprint` gives for the run that resumes.
        required: entries the caller reads (refused with the entry's name when missing).

    Raises:
        CheckpointError: the file is missing, unreadable, not a torchrl_bv checkpoint, lacks
            a ``required`` entry, or its fingerprint differs from ``fingerprint`` (the message
            names the parts).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({reason})") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: not a torchrl_bv checkpoint of format {CHECKPOINT_FORMAT} "
            f"(got format {data.get('format') if isinstance(data, dict) else None!r})"
        )
    missing = [key for key in required if key not in data]
    if missing:
        raise CheckpointError(
            f"{path}: damaged checkpoint, it lacks its {missing[0]!r} entry; delete it to "
            "restart the run from epoch 0 (resume=true), or restore it"
        )
    if fingerprint is not None:
        saved = data.get("fingerprint", {})
        if not isinstance(saved, Mapping):
            saved = {}
        differ = [k for k in fingerprint if saved.get(k) != fingerprint[k]]
        if differ:
            details = ", ".join(f"{k}: {saved.get(k)!r} != {fingerprint[k]!r}" for k in differ)
            raise CheckpointError(
                f"{path}: written by a different run (recipe or model); {details}. "
                "Use another checkpoint directory or resume=False"
            )
    return data
