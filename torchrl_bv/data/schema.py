"""The two reference environments and the tensors a dataset of each must hold.

A :class:`EnvSchema` knows an environment's short name (used by recipes and the command
line), its registered id, its default constructor arguments and, for given arguments, the
trailing shape and dtype of every stored tensor (``docs/architecture.md`` section 1). Each
environment of the registry (:mod:`torchrl_bv.environments`) names its schema;
:data:`ENV_SCHEMAS` is the registry's view of them, by name.

Examples:
    >>> from torchrl_bv.data.schema import get_schema
    >>> schema = get_schema("predator_prey")
    >>> fields = schema.fields(schema.default_kwargs)
    >>> fields[("adversary", "observation")]
    ((3, 16), torch.float32)
    >>> fields[("agent", "action")]
    ((1,), torch.int64)
    >>> get_schema("LunarLander-v3").name
    'lunar_lander'
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict.utils import NestedKey

from torchrl_bv.data.errors import DatasetError
from torchrl_bv.data.keys import KEYS, PREDATOR_PREY
from torchrl_bv.data.mpe import (
    OBSERVATION_DEFAULTS,
    SIMPLE_TAG_IDS,
    WORLD_DEFAULTS,
    canonical_kwargs,
    installed_simple_tag_id,
    simple_tag_obs_dims,
)

__all__ = [
    "ENV_SCHEMAS",
    "LUNAR_LANDER_SCHEMA",
    "PREDATOR_PREY_SCHEMA",
    "EnvSchema",
    "FieldSpec",
    "get_schema",
]

FieldSpec = tuple[tuple[int, ...], torch.dtype]


def _common_fields() -> dict[NestedKey, FieldSpec]:
    fields: dict[NestedKey, FieldSpec] = {key: ((1,), torch.bool) for key in KEYS.done_keys}
    fields[KEYS.episode] = ((), torch.int64)
    fields[KEYS.step] = ((), torch.int64)
    return fields


def _lunar_lander_fields(kwargs: Mapping[str, Any]) -> dict[NestedKey, FieldSpec]:
    fields = _common_fields()
    fields[KEYS.observation] = ((8,), torch.float32)
    fields[KEYS.next_observation] = ((8,), torch.float32)
    fields[KEYS.action] = ((2,), torch.float32)
    fields[KEYS.next_reward] = ((1,), torch.float32)
    return fields


def predator_prey_obs_dims(kwargs: Mapping[str, Any]) -> dict[str, int]:
    """Observation sizes of ``simple_tag`` (mpe2's layout; see :mod:`torchrl_bv.data.mpe`).

    Every agent sees its velocity (2), position (2), the obstacles (2 each), the other agents
    (2 each) and the velocities of the *good* agents other than itself (2 each); the
    partial-observability options in ``kwargs`` may change that (``compact`` mode).

    Examples:
        >>> predator_prey_obs_dims({"num_good": 1, "num_adversaries": 3, "num_obstacles": 2})
        {'adversary': 16, 'agent': 14}
    """
    return simple_tag_obs_dims(kwargs)


def _predator_prey_fields(kwargs: Mapping[str, Any]) -> dict[NestedKey, FieldSpec]:
    fields = _common_fields()
    dims = predator_prey_obs_dims(kwargs)
    counts = {
        PREDATOR_PREY.adversary: kwargs["num_adversaries"],
        PREDATOR_PREY.agent: kwargs["num_good"],
    }
    for group, n in counts.items():
        fields[KEYS.group(group, KEYS.observation)] = ((n, dims[group]), torch.float32)
        fields[KEYS.next_group(group, KEYS.observation)] = ((n, dims[group]), torch.float32)
        fields[KEYS.group(group, KEYS.action)] = ((n,), torch.int64)
        fields[KEYS.next_group(group, KEYS.reward)] = ((n, 1), torch.float32)
    return fields


@dataclass(frozen=True)
class EnvSchema:
    """One supported environment.

    Attributes:
        name: short name used by recipes and ``torchrl-bv collect`` (``"lunar_lander"``).
        env_id: the library's id (``"LunarLander-v3"``); for predator-prey the id of the
            installed mpe2 (``simple_tag_v4`` from mpe2 1.2, ``simple_tag_v3`` before).
        library: the package providing it.
        default_kwargs: constructor arguments used when none are given.
        make_fields: ``kwargs -> {key: (trailing shape, dtype)}`` of every stored tensor.
        groups: agent groups (empty for a single agent).
        aliases: other ids of the same world (earlier versions that give the same data).
        canonical: ``kwargs -> kwargs`` mapping arguments that give the same data to one form.
    """

    name: str
    env_id: str
    library: str
    default_kwargs: Mapping[str, Any]
    make_fields: Callable[[Mapping[str, Any]], dict[NestedKey, FieldSpec]]
    groups: tuple[str, ...] = field(default=())
    aliases: tuple[str, ...] = field(default=())
    canonical: Callable[[Mapping[str, Any]], dict[str, Any]] = field(default=dict)

    def full_kwargs(self, kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """``kwargs`` completed with the defaults, in canonical form."""
        return self.canonical({**self.default_kwargs, **(kwargs or {})})

    def fields(self, kwargs: Mapping[str, Any] | None = None) -> dict[NestedKey, FieldSpec]:
        """Expected ``{key: (trailing shape, dtype)}`` for constructor ``kwargs``."""
        return self.make_fields(self.full_kwargs(kwargs))

    def matches(self, name: str) -> bool:
        """Whether ``name`` is this environment's short name or id."""
        return name in (self.name, self.env_id, *self.aliases)


LUNAR_LANDER_SCHEMA = EnvSchema(
    name="lunar_lander",
    env_id="LunarLander-v3",
    library="gymnasium",
    default_kwargs={"continuous": True},
    make_fields=_lunar_lander_fields,
)
PREDATOR_PREY_SCHEMA = EnvSchema(
    name="predator_prey",
    env_id=installed_simple_tag_id(),
    library="mpe2",
    default_kwargs={**WORLD_DEFAULTS, **OBSERVATION_DEFAULTS},
    make_fields=_predator_prey_fields,
    groups=PREDATOR_PREY.groups,
    aliases=SIMPLE_TAG_IDS,
    canonical=canonical_kwargs,
)


class _RegistrySchemas(Mapping[str, EnvSchema]):
    """The schemas named by the environment registry, by environment name (read-only).

    Not a second registry: the names, their order and each schema come from
    :data:`torchrl_bv.environments.ENVIRONMENTS` (its ``schema`` references), looked up on
    access, so that a schema may live in a module that imports this one.
    """

    def __getitem__(self, name: str) -> EnvSchema:
        from torchrl_bv.environments import ENVIRONMENTS

        return ENVIRONMENTS[name].get_schema()

    def __iter__(self) -> Iterator[str]:
        from torchrl_bv.environments import ENVIRONMENTS

        return iter(ENVIRONMENTS)

    def __len__(self) -> int:
        from torchrl_bv.environments import ENVIRONMENTS

        return len(ENVIRONMENTS)

    def __repr__(self) -> str:
        return f"ENV_SCHEMAS({', '.join(self)})"


#: ``{name: EnvSchema}`` of every registered environment (:mod:`torchrl_bv.environments`).
ENV_SCHEMAS: Mapping[str, EnvSchema] = _RegistrySchemas()


def get_schema(name: str) -> EnvSchema:
    """The schema whose short name or id is ``name``.

    Raises:
        DatasetError: ``name`` is not a supported environment.
    """
    for schema in ENV_SCHEMAS.values():
        if schema.matches(name):
            return schema
    known = ", ".join(f"{s.name!r} ({s.env_id})" for s in ENV_SCHEMAS.values())
    raise DatasetError(None, f"env_name: unknown environment {name!r}; expected one of {known}")
