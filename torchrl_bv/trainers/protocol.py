"""The contract between a trainer and the loops that run it (``fit``, the Trainer hook).

:func:`~torchrl_bv.trainers.fit`, :class:`~torchrl_bv.trainers.TwinMetaHook`,
:func:`~torchrl_bv.trainers.run_fingerprint` and
:func:`~torchrl_bv.trainers.load_world_model` use a trainer through these members only,
so any object that has them (not only the twins and the fixed-alpha trainer) can be run,
checkpointed, resumed and loaded.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

from tensordict import TensorDictBase
from torch import nn

__all__ = [
    "WORLD_MODEL_STATE",
    "EpochTrainer",
    "announce_round",
    "check_trainer",
    "objective_stats",
]

# The entry of EpochTrainer.state_dict() that holds world_model.state_dict(); a checkpoint
# of fit stores the trainer's state under "trainer", so the trained model of a run is
# checkpoint["trainer"][WORLD_MODEL_STATE].
WORLD_MODEL_STATE = "world_model"


@runtime_checkable
class EpochTrainer(Protocol):
    """A trainer that trains a world model one epoch at a time.

    Attributes:
        world_model: the model being trained; after every epoch it holds the model that
            training keeps (for the twins, the winner).
        hyperparameter_names: the loss hyperparameters the trainer reports: every name
            ``n`` has a statistic ``f"{n}_mean"`` (``LOG_KEYS.mean(n)``) in the dict
            :meth:`train_epoch` returns (the progress bar of ``fit`` shows them).

    :meth:`state_dict` must hold ``world_model.state_dict()`` under the key
    :data:`WORLD_MODEL_STATE` (``"world_model"``), which is where
    :func:`~torchrl_bv.trainers.load_world_model` finds the trained model of a checkpoint,
    and must be loadable with ``torch.load(weights_only=True)``.

    Examples:
        >>> from torchrl_bv.meta import FixedAlphaTrainer
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> from torchrl_bv.objectives import IDMOLoss
        >>> trainer = FixedAlphaTrainer(IDMOLoss(GaussianWorldModel(2, 1, hidden_sizes=(4,))))
        >>> isinstance(trainer, EpochTrainer), trainer.hyperparameter_names
        (True, ['alpha'])
        >>> isinstance(object(), EpochTrainer)
        False
    """

    world_model: nn.Module

    @property
    def hyperparameter_names(self) -> list[str]:
        """Names ``n`` whose ``f"{n}_mean"`` statistic :meth:`train_epoch` returns."""
        ...

    def train_epoch(
        self, train_data: TensorDictBase, val_data: TensorDictBase | None = None
    ) -> dict[str, float]:
        """Trains one epoch; returns its statistics (names: ``torchrl_bv.names.LOG_KEYS``)."""
        ...

    def fingerprint(self) -> dict[str, str]:
        """Component name -> short description that a resumed checkpoint must match."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume, with the model under :data:`WORLD_MODEL_STATE`."""
        ...

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restores a :meth:`state_dict` in place."""
        ...


_MEMBERS = (
    "world_model",
    "hyperparameter_names",
    "train_epoch",
    "fingerprint",
    "state_dict",
    "load_state_dict",
)


def check_trainer(trainer: Any, name: str = "trainer") -> EpochTrainer:
    """Returns ``trainer`` if it has every member of :class:`EpochTrainer`.

    Raises:
        ValueError: naming the first missing member (one line).

    Examples:
        >>> check_trainer(object())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: trainer must be an EpochTrainer (...); object lacks world_model
    """
    for member in _MEMBERS:
        if not hasattr(trainer, member):
            raise ValueError(
                f"{name} must be an EpochTrainer (TwinMetaOptimizer, FixedAlphaTrainer or any "
                f"object with {', '.join(_MEMBERS[:-1])} and {_MEMBERS[-1]}); "
                f"{type(trainer).__name__} lacks {member}"
            )
    return trainer


def announce_round(objective: object, index: int) -> None:
    """Calls ``objective.begin_round(index)`` if the objective has that method.

    Examples:
        >>> class Seen:
        ...     def begin_round(self, index):
        ...         self.index = index
        >>> objective = Seen()
        >>> announce_round(objective, 3)
        >>> objective.index
        3
        >>> announce_round(lambda model, data: 0.0, 3)  # no such method: nothing happens
    """
    hook = getattr(objective, "begin_round", None)
    if callable(hook):
        hook(index)


def objective_stats(objective: object) -> dict[str, float]:
    """``objective.stats()`` as floats, or ``{}`` if the objective has no such method.

    Examples:
        >>> class Costly:
        ...     def stats(self):
        ...         return {"meta_env_steps": 50}
        >>> objective_stats(Costly()), objective_stats(None)
        ({'meta_env_steps': 50.0}, {})
    """
    hook = getattr(objective, "stats", None)
    if not callable(hook):
        return {}
    return {str(name): float(value) for name, value in hook().items()}
