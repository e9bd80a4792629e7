"""The twin meta-optimiser as a torchrl ``Trainer`` hook, and an offline epoch source."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.trainers import Trainer
from torchrl.trainers.trainers import OptimizationStepper

from torchrl_bv._checks import is_int
from torchrl_bv.trainers.protocol import EpochTrainer, check_trainer

__all__ = ["OfflineEpochs", "TwinMetaHook"]


class OfflineEpochs:
    """A collector-like iterable serving the whole training split, ``epochs`` times.

    It lets a torchrl ``Trainer`` run on offline data.

    Each "collected batch" is one epoch of data; pair it with :class:`TwinMetaHook` and
    ``optim_steps_per_batch=1`` so that one Trainer iteration is one meta-optimised epoch,
    and ``total_frames = epochs * len(train_data)``.

    Args:
        train_data: training transitions ``[N]``.
        epochs: number of iterations.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> data = TensorDict(observation=torch.zeros(5, 2), batch_size=[5])
        >>> [td.numel() for td in OfflineEpochs(data, epochs=2)]
        [5, 5]
    """

    init_random_frames = 0

    def __init__(self, train_data: TensorDictBase, epochs: int) -> None:
        if not is_int(epochs) or epochs < 1:
            raise ValueError(f"epochs must be a positive int, got {epochs!r}")
        self.train_data = train_data
        self.epochs = epochs
        self._done = 0

    def __iter__(self) -> Iterator[TensorDictBase]:
        while self._done < self.epochs:
            self._done += 1
            yield self.train_data

    def shutdown(self, *args: Any, **kwargs: Any) -> None:
        """Nothing to release (present for the Trainer's clean-up)."""

    def state_dict(self) -> dict[str, Any]:
        """Epochs already served."""
        return {"done": self._done}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`."""
        self._done = int(state_dict["done"])


class TwinMetaHook(OptimizationStepper):
    """Runs a :class:`~torchrl_bv.meta.TwinMetaOptimizer` inside a torchrl ``Trainer``.

    Any :class:`~torchrl_bv.trainers.EpochTrainer` works the same way (e.g. a
    :class:`~torchrl_bv.trainers.FixedAlphaTrainer`).

    It is the Trainer's optimisation stepper (a :class:`~torchrl.trainers.TrainerHookBase`):
    each optimisation step trains one full epoch on the ``sub_batch`` the Trainer hands over
    (with :class:`OfflineEpochs` the whole training split), scores it on ``val_data`` and
    returns the epoch statistics (``alpha_mean``, ``meta_delta``, ``train_nll_mean``, ...) as
    detached scalars, which the Trainer averages and logs (``auto_log_optim_steps``; step =
    collected frames). Its :meth:`state_dict` is the meta-trainer's, so Trainer checkpoints
    include the twins, the policy and their optimisers.

    Args:
        meta_trainer: the :class:`~torchrl_bv.trainers.EpochTrainer` whose
            ``train_epoch`` runs one epoch.
        val_data: validation transitions for the meta-objective.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.trainers import Trainer
        >>> from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import IDMOLoss
        >>> def transitions(n):
        ...     obs = torch.randn(n, 2)
        ...     return TensorDict(observation=obs, action=torch.zeros(n, 1),
        ...                       next=TensorDict(observation=obs * 0.5, batch_size=[n]),
        ...                       batch_size=[n])
        >>> train, val = transitions(64), transitions(16)
        >>> loss = IDMOLoss(GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train))
        >>> hook = TwinMetaHook(TwinMetaOptimizer(loss, WeightedMeanWorst(0.5)), val)
        >>> trainer = Trainer(collector=OfflineEpochs(train, epochs=2), total_frames=128,
        ...                   frame_skip=1, optim_steps_per_batch=1, loss_module=loss,
        ...                   optimization_stepper=hook, progress_bar=False)
        >>> trainer.train()
        >>> hook.meta_trainer.epoch
        2
    """

    def __init__(self, meta_trainer: EpochTrainer, val_data: TensorDictBase | None) -> None:
        self.meta_trainer = check_trainer(meta_trainer, "meta_trainer")
        self.val_data = val_data
        self.last_stats: dict[str, float] = {}

    def step(self, trainer: Trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        """One meta-optimised epoch on ``sub_batch``; returns its statistics."""
        self.last_stats = self.meta_trainer.train_epoch(sub_batch, self.val_data)
        return TensorDict(
            {k: torch.tensor(float(v)) for k, v in self.last_stats.items()}, batch_size=[]
        )

    def state_dict(self) -> dict[str, Any]:
        """The meta-trainer's state (twins, optimisers, policy, RNG, epoch)."""
        return self.meta_trainer.state_dict()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`."""
        self.meta_trainer.load_state_dict(state_dict)

    def register(self, trainer: Trainer, name: str = "optimization_stepper") -> None:
        """Makes this hook the Trainer's optimisation stepper and checkpointed module."""
        trainer.optimization_stepper = self
        super().register(trainer, name=name)
