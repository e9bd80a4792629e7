"""Every TensorDict key of the transition datasets, declared once.

The layout is the contract of ``docs/architecture.md`` section 1: world models, losses and
meta-objectives read these keys, collectors write them.

Examples:
    >>> from torchrl_bv.data.keys import KEYS, PREDATOR_PREY
    >>> KEYS.next_observation
    ('next', 'observation')
    >>> KEYS.group(PREDATOR_PREY.adversary, KEYS.observation)
    ('adversary', 'observation')
    >>> KEYS.next_group(PREDATOR_PREY.agent, KEYS.reward)
    ('next', 'agent', 'reward')
"""

from __future__ import annotations

from dataclasses import dataclass

from tensordict.utils import NestedKey

__all__ = [
    "KEYS",
    "OPERATOR_KEYS",
    "PREDATOR_PREY",
    "OperatorKeys",
    "PredatorPreyGroups",
    "TransitionKeys",
]


def _flat(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


@dataclass(frozen=True)
class TransitionKeys:
    """Keys of one transition ``(s, a, r, s', done)`` plus its place in an episode.

    Attributes:
        observation: current observation (per group for multi-agent data).
        action: action taken (per group for multi-agent data).
        reward: reward, stored under ``next`` (torchrl convention).
        done: episode ended (terminated or truncated), stored under ``next``.
        terminated: episode ended by the MDP, stored under ``next``.
        truncated: episode cut by a time limit, stored under ``next``.
        next: the sub-TensorDict holding the outcome of the step.
        episode: int64 episode id, unique within a dataset.
        step: int64 index of the transition inside its episode (0, 1, ...).
    """

    observation: str = "observation"
    action: str = "action"
    reward: str = "reward"
    done: str = "done"
    terminated: str = "terminated"
    truncated: str = "truncated"
    next: str = "next"
    episode: str = "episode"
    step: str = "step"

    @property
    def next_observation(self) -> tuple[str, str]:
        """``("next", "observation")``."""
        return (self.next, self.observation)

    @property
    def next_reward(self) -> tuple[str, str]:
        """``("next", "reward")``."""
        return (self.next, self.reward)

    @property
    def next_done(self) -> tuple[str, str]:
        """``("next", "done")``."""
        return (self.next, self.done)

    @property
    def next_terminated(self) -> tuple[str, str]:
        """``("next", "terminated")``."""
        return (self.next, self.terminated)

    @property
    def next_truncated(self) -> tuple[str, str]:
        """``("next", "truncated")``."""
        return (self.next, self.truncated)

    @property
    def done_keys(self) -> tuple[tuple[str, str], ...]:
        """The three top-level done flags under ``next``."""
        return (self.next_done, self.next_terminated, self.next_truncated)

    def group(self, group: str | None, key: NestedKey) -> NestedKey:
        """``key`` nested under agent ``group`` (``None``: the single-agent key itself)."""
        return key if group is None else (group, *_flat(key))

    def next_group(self, group: str | None, key: NestedKey) -> tuple[str, ...]:
        """``("next", group, key)`` (``("next", key)`` when ``group`` is ``None``)."""
        return (self.next, *_flat(self.group(group, key)))


@dataclass(frozen=True)
class PredatorPreyGroups:
    """Agent groups of MPE ``simple_tag`` as torchrl's ``PettingZooWrapper`` names them.

    Attributes:
        adversary: the predators (``adversary_0`` ... in mpe2).
        agent: the prey (``agent_0``).
    """

    adversary: str = "adversary"
    agent: str = "agent"

    @property
    def groups(self) -> tuple[str, str]:
        """Both group names, predators first (the order of mpe2's agent list)."""
        return (self.adversary, self.agent)


@dataclass(frozen=True)
class OperatorKeys:
    """Recurrent state of the human-like operators, carried between steps by torchrl.

    These entries live in the collector's TensorDicts only; they are not stored in datasets.

    Attributes:
        is_init: ``InitTracker`` flag marking the first observation of an episode.
        history: the observations the pilot has not reacted to yet (reaction delay).
        noise: the pilot's slowly drifting input error.
        overcorrection: steps left in the current over-correction.
    """

    is_init: str = "is_init"
    history: tuple[str, str] = ("operator", "history")
    noise: tuple[str, str] = ("operator", "noise")
    overcorrection: tuple[str, str] = ("operator", "overcorrection")


KEYS = TransitionKeys()
PREDATOR_PREY = PredatorPreyGroups()
OPERATOR_KEYS = OperatorKeys()
