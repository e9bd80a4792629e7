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
from torchrl_bv.names import CHECKPOINTS_DIR
from torchrl_bv.trainers.errors import CheckpointError
from torchrl_bv.trainers.protocol import WORLD_MODEL_STATE, EpochTrainer, check_trainer

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_NAME",
    "digest",
    "get_rng_state",
    "load_checkpoint",
    "load_world_model",
    "run_fingerprint",
    "save_checkpoint",
    "set_rng_state",
]

CHECKPOINT_FORMAT = 1
CHECKPOINT_NAME = "last.pt"  # what fit writes into its checkpoint directory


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


def digest(obj: Any) -> str:
    """A short SHA-256 hash of a string, or of an object's sorted JSON."""
    text = obj if isinstance(obj, str) else json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_fingerprint(
    trainer: EpochTrainer, config: Mapping[str, Any] | None = None
) -> dict[str, str]:
    """What a checkpoint must agree on to be resumed: trainer, optimiser, model, config...

    Args:
        trainer: an :class:`~torchrl_bv.trainers.EpochTrainer` (e.g. a
            :class:`~torchrl_bv.meta.TwinMetaOptimizer` or a
            :class:`~torchrl_bv.trainers.FixedAlphaTrainer`); its ``fingerprint()``.
        config: the run's configuration (e.g. the recipe); only JSON-serialisable content
            matters. Leave out what may change on resume, such as the number of epochs.

    Returns:
        Component name -> short hash (or description); compared one by one on resume so
        that the error names what differs.

    Examples:
        >>> from torchrl_bv.trainers import FixedAlphaTrainer
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import MeanNLLLoss
        >>> trainer = FixedAlphaTrainer(MeanNLLLoss(GaussianWorldModel(2, 1, hidden_sizes=(4,))))
        >>> sorted(run_fingerprint(trainer, {"env": "lunar_lander"}))
        ['config', 'loss', 'model', 'optimizer', 'policy', 'trainer']
        >>> run_fingerprint(trainer)["optimizer"]
        'torchrl_bv.optim.tadam.TAdam'
    """
    check_trainer(trainer)
    return {**trainer.fingerprint(), "config": digest(dict(config) if config is not None else {})}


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


def _checkpoint_file(path: Path) -> Path:
    """``path`` itself, or the checkpoint ``fit`` wrote in it (or in its run directory)."""
    if not path.is_dir():
        return path
    for candidate in (path / CHECKPOINT_NAME, path / CHECKPOINTS_DIR / CHECKPOINT_NAME):
        if candidate.is_file():
            return candidate
    return path / CHECKPOINTS_DIR / CHECKPOINT_NAME


def load_world_model(path: str | os.PathLike, world_model: nn.Module) -> nn.Module:
    """Loads the trained model of a :func:`~torchrl_bv.trainers.fit` checkpoint.

    The checkpoint is read with ``torch.load(weights_only=True)``; the model is the
    trainer's :data:`~torchrl_bv.trainers.protocol.WORLD_MODEL_STATE` entry (the kept
    model: for the twins, the winner of the last round), normalisers included, loaded
    into ``world_model`` in place. To get a run's model from its ``config.yaml`` as well,
    build the model of the recipe first (``torchrl-bv evaluate`` does).

    Args:
        path: the checkpoint file, the checkpoint directory of ``fit`` (holding
            ``last.pt``), or a run directory of ``torchrl-bv train`` (holding
            ``checkpoints/last.pt``).
        world_model: a model of the same architecture as the trained one (e.g. built
            from the same recipe); it receives the weights.

    Returns:
        ``world_model``, holding the trained weights (its training/eval mode unchanged).

    Raises:
        CheckpointError: no checkpoint there, not a readable torchrl_bv checkpoint, or its
            model does not fit ``world_model`` (one line naming the file and the reason).

    Examples:
        >>> import tempfile
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import MeanNLLLoss
        >>> from torchrl_bv.trainers import FixedAlphaTrainer, fit
        >>> n = 64
        >>> data = TensorDict(observation=torch.randn(n, 2), action=torch.randn(n, 1),
        ...                   next=TensorDict(observation=torch.randn(n, 2), batch_size=[n]),
        ...                   batch_size=[n])
        >>> model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(data)
        >>> run = tempfile.mkdtemp()
        >>> _ = fit(FixedAlphaTrainer(MeanNLLLoss(model)), data, data, epochs=1, logger=None,
        ...         checkpoint_dir=run, progress=False)
        >>> fresh = load_world_model(run, GaussianWorldModel(2, 1, hidden_sizes=(8,)))
        >>> all(torch.equal(p, q) for p, q in zip(fresh.parameters(), model.parameters()))
        True
    """
    path = Path(path)
    file = _checkpoint_file(path)
    state = load_checkpoint(file, required=("trainer",))
    try:
        world_model.load_state_dict(state["trainer"][WORLD_MODEL_STATE])
    except (KeyError, TypeError, RuntimeError) as err:
        reason = " ".join(str(err).split())[:200] or type(err).__name__
        raise CheckpointError(
            f"{file}: its world model does not fit the given {type(world_model).__name__} "
            f"({reason})"
        ) from None
    return world_model
