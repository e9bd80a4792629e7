"""The epoch-trainer base shared by the twin meta-optimiser and the fixed-alpha trainer.

:class:`EpochTrainerBase` implements the :class:`~torchrl_bv.trainers.EpochTrainer`
contract up to one method, :meth:`~EpochTrainerBase._train_epoch`: data selection and
the reproducible batch order, validation statistics, the epoch counter, the fingerprint
and the shared part of the state. :func:`learner_groups` tells an optimiser which
parameters hold several agents' (or learners') weights.
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_bv._checks import is_int, is_real
from torchrl_bv.names import LOG_KEYS, EpochLogKeys
from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import check_trainable
from torchrl_bv.trainers.checkpoint import digest
from torchrl_bv.trainers.protocol import WORLD_MODEL_STATE

__all__ = [
    "LOG_KEYS",
    "EpochLogKeys",
    "EpochTrainerBase",
    "column_stats",
    "learner_groups",
    "learner_layout",
    "model_data_keys",
]


_TRACKED_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _check_val_objectives(
    val_objectives: Mapping[str, Callable[[nn.Module, TensorDictBase], float]] | None,
) -> dict[str, Callable[[nn.Module, TensorDictBase], float]]:
    if val_objectives is None:
        return {}
    if not isinstance(val_objectives, Mapping):
        raise ValueError(
            f"val_objectives must be a mapping name -> callable, got {type(val_objectives)}"
        )
    reserved = {f.default for f in fields(EpochLogKeys)}
    for name, objective in val_objectives.items():
        if not isinstance(name, str) or not _TRACKED_NAME.fullmatch(name):
            raise ValueError(
                f"val_objectives: names must be letters, digits, '_', '.' or '-' (they name "
                f"log files), got {name!r}"
            )
        if LOG_KEYS.tracked(name) in reserved:
            raise ValueError(f"val_objectives: {name!r} would overwrite the statistic val_{name}")
        if not callable(objective):
            raise ValueError(
                f"val_objectives[{name!r}] must be a callable (world_model, data) -> float, "
                f"got {objective!r}"
            )
    return dict(val_objectives)


def _positive_int(name: str, value: int) -> int:
    if not is_int(value) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def _non_negative_float(name: str, value: float) -> float:
    if not is_real(value) or not value >= 0.0:
        raise ValueError(f"{name} must be a float >= 0, got {value!r}")
    return float(value)


def model_data_keys(world_model: nn.Module) -> list[NestedKey]:
    """The TensorDict entries a world model reads to score transitions."""
    keys: list[NestedKey] = []
    for sub in world_model.submodels():
        tk = sub.tensor_keys
        for key in (tk.observation, tk.action, tk.next_observation, tk.mask):
            if key not in keys:
                keys.append(key)
    return keys


def learner_layout(world_model: nn.Module) -> dict[str, tuple[int, int | None]]:
    """Parameter name -> ``(first column, n_agents)`` of the model it belongs to.

    ``n_agents`` is ``None`` for a single-agent model (one column, no agent dimension),
    else the parameter's leading dimension indexes the agents of its group.

    Examples:
        >>> from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
        >>> model = MultiGroupWorldModel({
        ...     "a": GaussianWorldModel(2, 1, group="a", n_agents=3, hidden_sizes=()),
        ...     "b": GaussianWorldModel(2, 1, group="b", n_agents=1, hidden_sizes=())})
        >>> learner_layout(model)
        {'groups.a.net.weights.0': (0, 3), 'groups.a.net.biases.0': (0, 3), \
'groups.b.net.weights.0': (3, 1), 'groups.b.net.biases.0': (3, 1)}
    """
    owner = {}
    column = 0
    for sub in world_model.submodels():
        for p in sub.parameters():
            owner[id(p)] = (column, sub.n_agents)
        column += sub.num_columns
    return {name: owner[id(p)] for name, p in world_model.named_parameters()}


def learner_groups(world_model: torch.nn.Module) -> list[dict[str, Any]]:
    """The model's parameters as groups with ``learner_dims``: 1 for agent-batched ones.

    An agent-batched parameter ``[A, ...]`` holds ``A`` agents' own weights; t-Adam must
    treat each agent as its own learner (its Student-t weight reduces over one agent's
    slice), as it would step ``A`` separate models.
    """
    layout = learner_layout(world_model)
    groups: dict[int, list[torch.Tensor]] = {}
    for name, p in world_model.named_parameters():
        groups.setdefault(0 if layout[name][1] is None else 1, []).append(p)
    return [{"params": params, "learner_dims": dims} for dims, params in groups.items()]


class EpochTrainerBase(ABC):
    """Data handling, statistics and RNG shared by the twin and fixed-alpha trainers.

    An :class:`~torchrl_bv.trainers.EpochTrainer`: subclasses implement
    :meth:`_train_epoch` (and ``state_dict``/``load_state_dict`` on top of
    :meth:`_base_state`, with the model under ``"world_model"``); :meth:`train_epoch` does
    the bookkeeping. A subclass must set ``self.optimizer`` (it is part of the
    :meth:`fingerprint`).
    """

    optimizer: torch.optim.Optimizer

    def __init__(
        self,
        loss_module: LossModule,
        meta_objective: Callable[[nn.Module, TensorDictBase], float] | None,
        *,
        batch_size: int,
        lr: float,
        optimizer_kwargs: dict[str, Any] | None,
        seed: int,
        drop_last: bool,
        val_statistics: bool,
        val_objectives: Mapping[str, Callable[[nn.Module, TensorDictBase], float]] | None = None,
    ) -> None:
        if not isinstance(loss_module, LossModule) or not hasattr(loss_module, "world_model"):
            raise ValueError(
                "loss_module must be a torchrl_bv.objectives loss (a torchrl LossModule with a "
                f"world_model), got {type(loss_module).__name__}"
            )
        check_trainable(loss_module)  # they minimise objective(): reduction="mean" only
        if meta_objective is not None and not callable(meta_objective):
            raise ValueError(
                "meta_objective must be a callable (world_model, data) -> float, got "
                f"{meta_objective!r}"
            )
        if not is_int(seed):
            raise ValueError(f"seed must be an int, got {seed!r}")
        for name, value in (("drop_last", drop_last), ("val_statistics", val_statistics)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        self.val_objectives = _check_val_objectives(val_objectives)
        self.loss_module = loss_module
        self.world_model: nn.Module = loss_module.world_model
        self.meta_objective = meta_objective
        self.batch_size = _positive_int("batch_size", batch_size)
        self.lr = _non_negative_float("lr", lr)
        self.optimizer_kwargs = dict(optimizer_kwargs or {})
        self.seed = seed
        self.drop_last = drop_last
        self.val_statistics = val_statistics
        self.epoch = 0
        self.generator = torch.Generator().manual_seed(seed)
        # The loss's in_keys add the sample masks it honours, e.g. ("collector", "mask").
        self._data_keys = list(
            dict.fromkeys([*model_data_keys(self.world_model), *loss_module.in_keys])
        )
        self._selected: tuple[TensorDictBase, TensorDictBase] | None = None

    # ------------------------------------------------------------------ data
    def _select(self, data: TensorDictBase) -> TensorDictBase:
        if self._selected is not None and self._selected[0] is data:
            return self._selected[1]
        if data.batch_dims != 1 or data.batch_size.numel() == 0:
            raise ValueError(
                f"train_data must be a non-empty TensorDict of transitions [N], got batch size "
                f"{tuple(data.batch_size)}"
            )
        selected = data.select(*self._data_keys, strict=False)
        self._selected = (data, selected)
        return selected

    def epoch_batches(self, train_data: TensorDictBase) -> list[TensorDictBase]:
        """This epoch's mini-batches: one shuffle from ``self.generator``, then slices.

        The whole split is gathered once in the shuffled order and cut into contiguous
        slices, so no TensorDict is built per sample and the batch order is reproducible.
        """
        data = self._select(train_data)
        perm = torch.randperm(data.shape[0], generator=self.generator).to(data.device)
        batches = list(data[perm].split(self.batch_size))
        if self.drop_last and len(batches) > 1 and batches[-1].shape[0] < self.batch_size:
            batches.pop()
        return batches

    # ------------------------------------------------------------ statistics
    def _validation_statistics(
        self,
        val_data: TensorDictBase | None,
        nll: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> dict[str, float]:
        """``val_nll_mean``/``val_nll_worst`` and the tracked objectives of ``world_model``.

        ``nll``: its ``nll_statistics(world_model, val_data)``, if already computed.
        """
        # meta sits on trainers (TwinMetaOptimizer is an EpochTrainerBase): imported here.
        from torchrl_bv.meta.objectives import nll_statistics

        if val_data is None:
            return {}
        stats = {}
        if self.val_statistics:
            mean, worst = nll_statistics(self.world_model, val_data) if nll is None else nll
            stats[LOG_KEYS.val_nll_mean] = float(mean.mean())
            stats[LOG_KEYS.val_nll_worst] = float(worst.mean())
        with torch.no_grad():
            for name, objective in self.val_objectives.items():
                stats[LOG_KEYS.tracked(name)] = float(objective(self.world_model, val_data))
        return stats

    def _meta(self, val_data: TensorDictBase | None) -> float:
        if self.meta_objective is None or val_data is None:
            return math.nan
        with torch.no_grad():
            return float(self.meta_objective(self.world_model, val_data))

    # ------------------------------------------------------------ interface
    @property
    def hyperparameter_names(self) -> list[str]:
        """The loss's own coefficients (``["alpha"]`` for a loss that declares none).

        Every name ``n`` has a ``f"{n}_mean"`` statistic in what :meth:`train_epoch`
        returns (Mean and Worst report their implied ``alpha``).
        """
        return list(getattr(self.loss_module, "coefficients", None) or ["alpha"])

    def fingerprint(self) -> dict[str, str]:
        """What a checkpoint of this trainer must agree on: trainer, optimiser, loss, model.

        Component name -> short description or hash; :func:`~torchrl_bv.trainers.fit`
        compares them one by one on resume, so that the error names what differs.
        """
        shapes = [(name, tuple(t.shape)) for name, t in self.world_model.state_dict().items()]
        optimizer = type(self.optimizer)
        return {
            "trainer": f"{type(self).__name__}/{self._fingerprint_variant()}",
            "optimizer": f"{optimizer.__module__}.{optimizer.__qualname__}",
            "loss": type(self.loss_module).__name__,
            "model": f"{type(self.world_model).__name__}:{digest(shapes)}",
            "policy": digest(self._fingerprint_policy()),
        }

    def _fingerprint_variant(self) -> str:
        """How the trainer runs the model (the twins' vectorisation); ``"single"`` here."""
        return "single"

    def _fingerprint_policy(self) -> str:
        """A description of the meta-policy (names, ranges, shapes); ``"none"`` here."""
        return "none"

    def train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None = None
    ) -> dict[str, float]:
        """Trains one epoch on ``train_data`` and scores on ``val_data``; returns the stats.

        The keys of the returned dict are :data:`LOG_KEYS` (plus the hyperparameters).
        """
        stats = self._train_epoch(train_data, val_data)
        stats[LOG_KEYS.epoch] = float(self.epoch)
        self.epoch += 1
        return stats

    @abstractmethod
    def _train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None
    ) -> dict[str, float]:
        raise NotImplementedError

    def _base_state(self) -> dict[str, Any]:
        """Epoch, batch-order RNG and the model (under ``"world_model"``)."""
        return {
            "epoch": self.epoch,
            "generator": self.generator.get_state(),
            WORLD_MODEL_STATE: self.world_model.state_dict(),
        }

    def _load_base_state(self, state: Mapping[str, Any]) -> None:
        """Restores what :meth:`_base_state` returned."""
        self.world_model.load_state_dict(state[WORLD_MODEL_STATE])
        self.epoch = int(state["epoch"])
        self.generator.set_state(state["generator"])


def column_stats(nll: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Batch mean and worst raw NLL per column (detached), ``[M]`` each.

    A column without a valid sample has mean 0 and worst ``-inf``.
    """
    nll = nll.detach()
    return F.column_mean(nll, mask), F.column_worst(nll, mask, empty=-math.inf)
