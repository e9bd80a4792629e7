"""Machinery shared by the twin meta-optimiser and the fixed-alpha trainer."""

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

from torchrl_bv.meta.objectives import nll_statistics
from torchrl_bv.names import LOG_KEYS, EpochLogKeys
from torchrl_bv.objectives import functional as F
from torchrl_bv.objectives.common import check_trainable

__all__ = ["LOG_KEYS", "EpochLogKeys"]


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
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def _non_negative_float(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0.0:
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


class EpochTrainerBase(ABC):
    """Data handling, statistics and RNG shared by the twin and fixed-alpha trainers.

    Subclasses implement :meth:`_train_epoch`; :meth:`train_epoch` does the bookkeeping.
    """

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
        if isinstance(seed, bool) or not isinstance(seed, int):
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
    def _validation_statistics(self, val_data: TensorDictBase | None) -> dict[str, float]:
        if val_data is None:
            return {}
        stats = {}
        if self.val_statistics:
            mean, worst = nll_statistics(self.world_model, val_data)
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
        return {"epoch": self.epoch, "generator": self.generator.get_state()}

    def _load_base_state(self, state: dict[str, Any]) -> None:
        self.epoch = int(state["epoch"])
        self.generator.set_state(state["generator"])


def column_stats(nll: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Batch mean and worst raw NLL per column (detached), ``[M]`` each.

    A column without a valid sample has mean 0 and worst ``-inf``.
    """
    nll = nll.detach()
    return F.column_mean(nll, mask), F.column_worst(nll, mask, empty=-math.inf)
