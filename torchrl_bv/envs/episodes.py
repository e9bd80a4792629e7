"""Episodes in the real environments: seeded rollouts, their scores, and the yardsticks.

An episode is a torchrl ``rollout`` of a policy in the real environment from
``env.reset(seed=seed)`` (torch's global generator seeded with the same ``seed``, so that a
planner's or a random policy's draws repeat too), returned in the dataset layout of
``docs/architecture.md`` (``"episode"`` and ``"step"`` included), so the world models'
open-loop error along the executed trajectory is computed like on a test split.

The environment registry (:mod:`torchrl_bv.environments`) names the functions of this
module that an environment's closed-loop evaluation uses: its real environment
(:func:`make_lunar_lander`), its score of an episode (:func:`lunar_lander_metrics`,
:func:`predator_prey_metrics`), the scripted partner of a planner
(:func:`scripted_controller`) and its yardsticks, each ``(real env) -> policy``:
:func:`heuristic_pilot` (gymnasium's ``heuristic`` LunarLander pilot, :class:`HeuristicPilot`),
:func:`random_actions` (torchrl's :class:`~torchrl.envs.utils.RandomPolicy`), and for
predator-prey the scripted predators that produced the data (:func:`scripted_predators`)
and uniformly random predator moves (:func:`random_predators`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase, GymEnv
from torchrl.envs.utils import RandomPolicy

from torchrl_bv.data.keys import KEYS, PREDATOR_PREY
from torchrl_bv.data.operators import PredatorPreyConfig, PredatorPreyController
from torchrl_bv.data.schema import ENV_SCHEMAS
from torchrl_bv.envs.lunar_lander import LUNAR_LANDER_PAD_HALF_WIDTH, TERMINAL_REWARD
from torchrl_bv.envs.pursuit import CAPTURE_RADIUS, prey_distances

__all__ = [
    "HeuristicPilot",
    "air_steps",
    "final_pad_distance",
    "final_speed",
    "heuristic_pilot",
    "lunar_lander_metrics",
    "make_lunar_lander",
    "predator_prey_metrics",
    "random_actions",
    "random_predators",
    "run_episode",
    "scored_episode",
    "scripted_controller",
    "scripted_predators",
    "timed_out",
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


def heuristic_pilot(env: EnvBase | None = None) -> HeuristicPilot:
    """The LunarLander ``heuristic`` yardstick: a :class:`HeuristicPilot` (``env`` unused)."""
    return HeuristicPilot()


def random_actions(env: EnvBase) -> RandomPolicy:
    """The ``random`` yardstick of a single-agent environment: uniform draws of its action.

    Examples:
        >>> env = make_lunar_lander()
        >>> run_episode(env, random_actions(env), seed=0, max_steps=5)["action"].shape
        torch.Size([5, 2])
        >>> env.close()
    """
    return RandomPolicy(env.action_spec)


def scripted_controller(
    config: PredatorPreyConfig | Mapping[str, Any] | None = None,
) -> PredatorPreyController:
    """The scripted predator-prey controllers of the data (both groups' actions).

    ``config`` is a :class:`~torchrl_bv.data.operators.PredatorPreyConfig` or a mapping of
    its fields (a run's ``dataset.operator``); ``None``: the defaults.

    Examples:
        >>> scripted_controller({"edge_fraction": 0.8}).config.edge_fraction
        0.8
    """
    if config is None or isinstance(config, PredatorPreyConfig):
        return PredatorPreyController(config or PredatorPreyConfig())
    return PredatorPreyController(PredatorPreyConfig(**config))


def scripted_predators(env: EnvBase | None = None) -> PredatorPreyController:
    """The predator-prey ``heuristic`` yardstick: the data's scripted controllers (defaults)."""
    return scripted_controller()


def random_predators(
    env: EnvBase, prey: TensorDictModuleBase | None = None
) -> TensorDictSequential:
    """Uniformly random predator moves, the prey driven by ``prey`` (a controller of both).

    ``prey`` writes both groups' actions (as
    :class:`~torchrl_bv.data.operators.PredatorPreyController` does; defaults to
    :func:`scripted_controller`); the predators' are then replaced by torchrl's
    :class:`~torchrl.envs.utils.RandomPolicy` draws. The predator-prey ``random``
    yardstick.

    Examples:
        >>> from torchrl_bv.data.collect import make_predator_prey_env
        >>> env = make_predator_prey_env()
        >>> episode = run_episode(env, random_predators(env), seed=0, max_steps=3)
        >>> episode["adversary", "action"].shape
        torch.Size([3, 3])
        >>> env.close()
    """
    group = PREDATOR_PREY.adversary
    key = KEYS.group(group, KEYS.action)
    moves = RandomPolicy(env.full_action_spec[key], action_key=key)
    return TensorDictSequential(scripted_controller() if prey is None else prey, moves)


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


def scored_episode(
    environment: Any,
    env: EnvBase,
    policy: Any,
    *,
    seed: int,
    max_steps: int,
    episode: int = 0,
    mpc: Any = None,
) -> tuple[TensorDictBase, dict[str, Any]]:
    """One seeded episode (:func:`run_episode`) and its record, as ``evaluation.json`` holds it.

    The record is ``{"episode", "seed"}``, then the registry entry's score of the episode
    (``environment.score(episode)``, e.g. ``return`` and ``steps``), its ``wall_seconds``
    and, when the policy plans with ``mpc`` (an :class:`~torchrl_bv.envs.MPCPolicy`, whose
    counters are reset first), the planning's ``planning_seconds`` (wall clock),
    ``planning_cpu_seconds`` (CPU time of this process), ``model_calls_per_step``
    (imagined steps per real step, each one batched model call) and ``model_batch``.

    Examples:
        >>> from torchrl_bv.environments import get_environment
        >>> lander = get_environment("lunar_lander")
        >>> env = lander.make_real_env()
        >>> _, record = scored_episode(lander, env, random_actions(env), seed=3, max_steps=5)
        >>> record["episode"], record["seed"], record["steps"], "planning_seconds" in record
        (0, 3, 5, False)
        >>> env.close()
    """
    if mpc is not None:
        mpc.reset_timing()
    begin = time.perf_counter()
    rollout = run_episode(env, policy, seed=seed, max_steps=max_steps, episode=episode)
    record: dict[str, Any] = {"episode": episode, "seed": seed}
    record.update(environment.score(rollout))
    record["wall_seconds"] = time.perf_counter() - begin
    if mpc is not None:
        record["planning_seconds"] = mpc.planning_seconds
        record["planning_cpu_seconds"] = mpc.planning_cpu_seconds
        record["model_calls_per_step"] = mpc.env.model_calls / mpc.planning_calls
        record["model_batch"] = mpc.env.model_samples / mpc.env.model_calls
    return rollout, record


def timed_out(episode: TensorDictBase) -> bool:
    """Whether an episode (of :func:`run_episode`) hit its step limit without terminating.

    The limit is ``max_steps`` or the environment's own (a truncation); an episode that
    ended with ``("next", "terminated")`` did not time out.
    """
    return not bool(episode.get(KEYS.next_terminated)[-1])


def final_pad_distance(episode: TensorDictBase) -> float:
    """Distance of the lander's final position to the pad's centre, in the state's units.

    The Euclidean norm of the final observation's ``(x, y)``. gymnasium's LunarLander
    state puts the pad's centre at ``(0, 0)`` (``y = 0``: the height at which the legs
    touch the pad) and measures ``x`` in half-widths of the viewport (10 world units, the
    arena's edge at ``|x| = 1``) and ``y`` in half-heights (6.67 world units), so the two
    axes have different world scales.

    Examples:
        >>> from tensordict import TensorDict
        >>> final = torch.tensor([[0.3, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
        >>> episode = TensorDict(next=TensorDict(observation=final, batch_size=[1]),
        ...                      batch_size=[1])
        >>> round(final_pad_distance(episode), 6)
        0.5
    """
    final = episode.get(KEYS.next_observation)[-1]
    return float(final[:2].norm())


def final_speed(episode: TensorDictBase) -> float:
    """Speed of the lander at the end of the episode: ``|(vx, vy)|`` of the final state.

    In the state's units (gymnasium scales the world velocity by 10 / 50 in ``x`` and
    6.67 / 50 in ``y``, i.e. half-viewport units per step); 0 at rest.

    Examples:
        >>> from tensordict import TensorDict
        >>> final = torch.tensor([[0.0, 0.0, -0.6, 0.8, 0.0, 0.0, 1.0, 1.0]])
        >>> episode = TensorDict(next=TensorDict(observation=final, batch_size=[1]),
        ...                      batch_size=[1])
        >>> round(final_speed(episode), 6)
        1.0
    """
    final = episode.get(KEYS.next_observation)[-1]
    return float(final[2:4].norm())


def air_steps(episode: TensorDictBase) -> int:
    """Steps flown until the first leg contact (all the episode's steps if no leg touched).

    The 1-based index of the first step after which a leg touches the ground (the leg
    flags, slots 6 and 7 of the next observation), so a lander whose leg touches down at
    the end of its 5th step flew 5 steps; an episode in which no leg ever touched (a
    hovering, drifting or timed-out flight) counts all its steps.

    Examples:
        >>> from tensordict import TensorDict
        >>> legs = torch.zeros(4, 8)
        >>> legs[2:, 7] = 1.0  # the right leg touches after the 3rd step
        >>> episode = TensorDict(next=TensorDict(observation=legs, batch_size=[4]),
        ...                      batch_size=[4])
        >>> air_steps(episode), air_steps(episode[:2])
        (3, 2)
    """
    legs = episode.get(KEYS.next_observation)[:, 6:8]
    contact = torch.nonzero((legs > 0.5).any(-1)).flatten()
    return int(contact[0]) + 1 if contact.numel() else int(episode.shape[0])


def lunar_lander_metrics(episode: TensorDictBase) -> dict[str, Any]:
    """Outcome of one LunarLander episode (the output of :func:`run_episode`).

    ``landed``: it ended with gymnasium's +100 (the lander came to rest); ``over_pad``: the
    final ``|x|`` is within the pad (between the flags, ``|x| <= 0.2``), whatever the
    height; ``success``: both, i.e. at rest on the pad;
    ``crashed``: it ended with -100 inside the arena (the body touched the ground);
    ``out_of_bounds``: it ended with ``|x| >= 1``; ``timeout``: it had not ended after the
    episode's last step. Also the ``return`` and ``steps``, and the graded outcome:
    ``final_distance`` (:func:`final_pad_distance`, to the pad's centre in the state's
    units), ``final_speed`` (:func:`final_speed`), ``air_steps`` (:func:`air_steps`, steps
    until the first leg contact) and ``touched_down`` (a leg touched the ground at some
    step).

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
    terminated = not timed_out(episode)
    last = float(reward[-1])
    x = float(final[0])
    landed = terminated and last == TERMINAL_REWARD
    failed = terminated and last == -TERMINAL_REWARD
    over_pad = abs(x) <= LUNAR_LANDER_PAD_HALF_WIDTH
    flown = air_steps(episode)
    touched = bool((episode.get(KEYS.next_observation)[:, 6:8] > 0.5).any())
    return {
        "return": float(reward.double().sum()),
        "steps": int(episode.shape[0]),
        "success": landed and over_pad,
        "landed": landed,
        "over_pad": over_pad,
        "crashed": failed and abs(x) < 1.0,
        "out_of_bounds": failed and abs(x) >= 1.0,
        "timeout": not terminated,
        "final_distance": final_pad_distance(episode),
        "final_speed": final_speed(episode),
        "air_steps": flown,
        "touched_down": touched,
    }


def predator_prey_metrics(episode: TensorDictBase) -> dict[str, Any]:
    """Capture statistics of one predator-prey episode (the output of :func:`run_episode`).

    A step captures when a predator is within the capture radius of the prey after it
    (mpe2 pays each predator +10 per such contact). ``capture``: some step did;
    ``capture_step``: the first one, counted from 1 (``None`` without a capture);
    ``captures``: predator-prey contacts summed over the steps; ``return``: one predator's
    summed reward (all predators get the same); ``steps``; ``timeout``: it ran to the step
    limit (:func:`timed_out`; simple_tag never terminates, so every episode does).

    Examples:
        >>> from torchrl_bv.data.collect import make_predator_prey_env
        >>> env = make_predator_prey_env()
        >>> m = predator_prey_metrics(run_episode(env, scripted_predators(), seed=0, max_steps=25))
        >>> m["steps"], m["timeout"], m["captures"] >= int(m["capture"])
        (25, True, True)
        >>> env.close()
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
        "timeout": timed_out(episode),
    }
