"""Closed-loop episodes in the real environments: policies, seeded episodes and their scores.

An episode is a torchrl ``rollout`` of a policy in the real environment from
``env.reset(seed=seed)`` (torch's global generator seeded with the same ``seed``, so that a
planner's or a random policy's draws repeat too), returned in the dataset layout of
``docs/architecture.md`` (``"episode"`` and ``"step"`` included), so the world models'
open-loop error along the executed trajectory is computed like on a test split.

Yardsticks: :class:`HeuristicPilot` (gymnasium's ``heuristic`` LunarLander pilot),
torchrl's :class:`~torchrl.envs.utils.RandomPolicy`, and for predator-prey the scripted
predators that produced the data (:class:`~torchrl_bv.data.operators.PredatorPreyController`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase, GymEnv
from torchrl.envs.utils import RandomPolicy

from torchrl_bv.data.keys import KEYS, PREDATOR_PREY
from torchrl_bv.data.schema import ENV_SCHEMAS
from torchrl_bv.envs.lunar_lander import LUNAR_LANDER_PAD_HALF_WIDTH, TERMINAL_REWARD
from torchrl_bv.envs.pursuit import CAPTURE_RADIUS, prey_distances

__all__ = [
    "HeuristicPilot",
    "lunar_lander_metrics",
    "make_lunar_lander",
    "predator_prey_metrics",
    "random_predators",
    "run_episode",
]


def make_lunar_lander() -> GymEnv:
    """One ``LunarLander-v3`` (continuous) as a torchrl ``GymEnv``, 1000 steps at most.

    Examples:
        >>> env = make_lunar_lander()
        >>> env.action_spec.shape, env.batch_size
        (torch.Size([2]), torch.Size([]))
        >>> env.close()
    """
    schema = ENV_SCHEMAS["lunar_lander"]
    return GymEnv(schema.env_id, **schema.default_kwargs)


class HeuristicPilot(TensorDictModuleBase):
    """gymnasium's ``heuristic`` LunarLander pilot (continuous) as a torchrl policy.

    Keyword Args:
        observation_key (NestedKey): defaults to ``"observation"``.
        action_key (NestedKey): defaults to ``"action"``.

    Examples:
        >>> env = make_lunar_lander()
        >>> episode = run_episode(env, HeuristicPilot(), seed=0, max_steps=1000)
        >>> lunar_lander_metrics(episode)["success"]
        True
        >>> env.close()
    """

    class _Unwrapped:
        continuous = True

    class _Env:  # what heuristic(env, s) reads: env.unwrapped.continuous
        def __init__(self) -> None:
            self.unwrapped = HeuristicPilot._Unwrapped()

    def __init__(
        self, *, observation_key: NestedKey = KEYS.observation, action_key: NestedKey = KEYS.action
    ) -> None:
        from gymnasium.envs.box2d.lunar_lander import heuristic

        super().__init__()
        self._heuristic = heuristic
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the pilot's action for every observation of the batch."""
        obs = tensordict.get(self.in_keys[0])
        flat = obs.reshape(-1, obs.shape[-1]).double().numpy()
        actions = np.stack([self._heuristic(self._Env(), s) for s in flat])
        action = torch.as_tensor(actions, dtype=obs.dtype).reshape(*obs.shape[:-1], 2)
        tensordict.set(self.out_keys[0], action)
        return tensordict


def random_predators(env: EnvBase, prey: TensorDictModuleBase) -> TensorDictSequential:
    """Uniformly random predator moves, the prey driven by ``prey`` (a controller of both).

    ``prey`` writes both groups' actions (as
    :class:`~torchrl_bv.data.operators.PredatorPreyController` does); the predators' are then
    replaced by torchrl's :class:`~torchrl.envs.utils.RandomPolicy` draws.
    """
    group = PREDATOR_PREY.adversary
    spec = env.full_action_spec.select((group, KEYS.action))
    return TensorDictSequential(prey, RandomPolicy(spec))


def run_episode(
    env: EnvBase, policy: Any, *, seed: int, max_steps: int, episode: int = 0
) -> TensorDictBase:
    """One seeded episode of ``policy`` in ``env``, at most ``max_steps`` steps, ``[T]``.

    ``env.reset(seed=seed)`` starts it and ``torch.manual_seed(seed)`` seeds the policy's
    draws; it ends at the first ``done`` (or after ``max_steps``). The result holds the
    rollout's entries plus ``"episode"`` (``episode``) and ``"step"`` (0, 1, ...).
    """
    torch.manual_seed(seed)
    start = env.reset(seed=seed)
    rollout = env.rollout(
        max_steps, policy, auto_reset=False, tensordict=start, break_when_any_done=True
    )
    steps = rollout.shape[0]
    rollout.set(KEYS.episode, torch.full((steps,), episode, dtype=torch.int64))
    rollout.set(KEYS.step, torch.arange(steps))
    return rollout


def lunar_lander_metrics(episode: TensorDictBase) -> dict[str, Any]:
    """Outcome of one LunarLander episode (the output of :func:`run_episode`).

    ``landed``: it ended with gymnasium's +100 (the lander came to rest); ``over_pad``: the
    final ``|x|`` is within the pad (between the flags, ``|x| <= 0.2``), whatever the
    height; ``success``: both, i.e. at rest on the pad;
    ``crashed``: it ended with -100 inside the arena (the body touched the ground);
    ``out_of_bounds``: it ended with ``|x| >= 1``; ``timeout``: it had not ended after the
    episode's last step. Also the ``return``, ``steps`` and ``final_distance`` (to the pad's
    centre, in the observation's units).

    Examples:
        >>> env = make_lunar_lander()
        >>> episode = run_episode(env, RandomPolicy(env.action_spec), seed=0, max_steps=1000)
        >>> m = lunar_lander_metrics(episode)
        >>> m["success"], m["crashed"] or m["out_of_bounds"] or m["timeout"]
        (False, True)
        >>> env.close()
    """
    reward = episode.get(KEYS.next_reward).squeeze(-1)
    final = episode.get(KEYS.next_observation)[-1]
    terminated = bool(episode.get(KEYS.next_terminated)[-1])
    last = float(reward[-1])
    x = float(final[0])
    landed = terminated and last == TERMINAL_REWARD
    failed = terminated and last == -TERMINAL_REWARD
    over_pad = abs(x) <= LUNAR_LANDER_PAD_HALF_WIDTH
    return {
        "return": float(reward.double().sum()),
        "steps": int(episode.shape[0]),
        "success": landed and over_pad,
        "landed": landed,
        "over_pad": over_pad,
        "crashed": failed and abs(x) < 1.0,
        "out_of_bounds": failed and abs(x) >= 1.0,
        "timeout": not terminated,
        "final_distance": float(final[:2].norm()),
    }


def predator_prey_metrics(episode: TensorDictBase) -> dict[str, Any]:
    """Capture statistics of one predator-prey episode (the output of :func:`run_episode`).

    A step captures when a predator is within the capture radius of the prey after it
    (mpe2 pays each predator +10 per such contact). ``capture``: some step did;
    ``capture_step``: the first one, counted from 1 (``None`` without a capture);
    ``captures``: predator-prey contacts summed over the steps; ``return``: one predator's
    summed reward (all predators get the same); ``steps``.
    """
    group = PREDATOR_PREY.adversary
    obs = episode.get(KEYS.next_group(group, KEYS.observation))
    contacts = (prey_distances(obs) < CAPTURE_RADIUS).sum(-1)  # [T]
    hits = torch.nonzero(contacts > 0).flatten()
    reward = episode.get(KEYS.next_group(group, KEYS.reward))[:, 0, 0]
    return {
        "return": float(reward.double().sum()),
        "steps": int(episode.shape[0]),
        "capture": bool(hits.numel() > 0),
        "capture_step": int(hits[0]) + 1 if hits.numel() else None,
        "captures": int(contacts.sum()),
    }
