"""The ``device`` recipe key: where training, the twins and the evaluations run.

``device=cpu`` (the default, so the reference numbers do not depend on the machine),
``cuda``, ``cuda:N``, ``mps``, or ``auto`` (``cuda`` when ``torch.cuda.is_available()``,
else ``cpu``). A device that this machine does not have is refused with one line before
anything is collected or trained.

Examples:
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_device("tpu")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchrl_bv.experiment.errors.ConfigError: device: expected cpu, cuda, ... got 'tpu'.
"""

from __future__ import annotations

import re
from typing import Any

import torch

from torchrl_bv.experiment.errors import ConfigError

__all__ = ["DEVICE_CHOICES", "resolve_device"]

DEVICE_CHOICES = "cpu, cuda, cuda:N, mps or auto"
_DEVICE = re.compile(r"cpu|cuda(:\d+)?|mps|auto")


def resolve_device(value: Any, key: str = "device") -> torch.device:
    """The :class:`torch.device` of the recipe's ``device`` value, checked on this machine.

    Args:
        value: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"`` or ``"auto"``.
        key: the recipe key named in the error message.

    Raises:
        ConfigError: one line naming ``key`` for an unknown device, or one this machine
            does not have (``device: cuda requested but torch.cuda.is_available() is
            False``).
    """
    text = str(value).strip().lower()
    if not isinstance(value, str) or not _DEVICE.fullmatch(text):
        raise ConfigError(f"{key}: expected {DEVICE_CHOICES}, got {value!r}.")
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(text)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(
                f"{key}: {text} requested but torch.cuda.is_available() is False; "
                f"use {key}=cpu (or {key}=auto)."
            )
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise ConfigError(f"{key}: {text} requested but torch.cuda.device_count() is {count}.")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(
            f"{key}: mps requested but torch.backends.mps.is_available() is False; use {key}=cpu."
        )
    return device
