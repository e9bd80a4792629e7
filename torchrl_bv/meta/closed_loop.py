"""The closed-loop meta-objective: a model scored by seeded MPC episodes in the real environment.

:class:`ClosedLoopScore` turns the model it is given into a planning policy (torchrl's
planner on the model as a :class:`~torchrl_bv.envs.ModelEnv`, with the planning reward and
termination of the environment registry, :mod:`torchrl_bv.environments`), flies ``episodes``
seeded episodes with it in the **real** environment and returns the negated mean of their
score (``return`` by default), so that, like every meta-objective, lower is better. This is
what ``torchrl-bv evaluate`` measures after training (the same policy, episode runner and
score: :meth:`~torchrl_bv.environments.Environment.mpc_policy`,
:func:`~torchrl_bv.envs.episodes.scored_episode`), made a criterion for the twins.

It is valid for the derivative-free twins because every twin is scored on the same real
episodes of its round (the same seeds, hence the same initial states and, for identical
policies, the same trajectories); scoring twins by their *imagined* returns would not be:
every model would grade its own predictions. The validation data the trainers pass are
not used.

Episode seeds. The trainers announce each meta round (``begin_round(index)``, see
:func:`~torchrl_bv.meta.objectives.announce_round`); episode ``i`` of round ``r`` starts
from ``env.reset(seed=seed + r * episodes + i)`` with torch seeded by the same number
(:func:`~torchrl_bv.envs.episodes.run_episode`): identical for every twin of a round, new
each round, the same for every run (as the validation split is), and reproduced by a
resumed run (the round index is derived from the trainer's epoch counter, which its
checkpoint restores). Called outside a round (before the first ``begin_round``, or after
training, e.g. on the test split) it uses the episodes of the last announced round
(round 0 at first). torch's global random state is restored after each call, so the
episodes do not change the draws of anything else.

Cost. The planning dominates: every real step runs ``iterations x horizon`` batched model
calls (``docs/planning.md``). :attr:`ClosedLoopScore.env_steps` and
:attr:`~ClosedLoopScore.planning_cpu_seconds` add up what the objective cost;
:meth:`~ClosedLoopScore.stats` hands the trainers the part since its previous call, logged
per epoch as ``meta_env_steps`` and ``meta_planning_seconds``.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_bv._checks import SEED_MAX, is_int
from torchrl_bv.environments import Environment, get_environment
from torchrl_bv.names import LOG_KEYS

__all__ = ["DEFAULT_PLANNER", "ClosedLoopScore", "check_closed_loop_options"]

#: The planner of :class:`ClosedLoopScore` when none is given (a modest CEM, sized for a
#: CPU; ``recipes/meta_objective/closed_loop.yaml`` holds the same). Keys given override it.
DEFAULT_PLANNER: dict[str, Any] = {
    "name": "cem",
    "horizon": 10,
    "population": 50,
    "iterations": 3,
    "elites": 5,
}


def _planner_options(planner: Mapping[str, Any] | None) -> dict[str, Any]:
    """``DEFAULT_PLANNER`` updated with ``planner``, checked by ``check_planner_options``."""
    from torchrl_bv.envs import check_planner_options

    if planner is not None and not isinstance(planner, Mapping):
        raise ValueError(f"planner: expected a mapping of planner options, got {planner!r}.")
    options = {**DEFAULT_PLANNER, **(planner or {})}
    known = set(inspect.signature(check_planner_options).parameters)
    for key in options:
        if key not in known:
            raise ValueError(
                f"planner.{key}: not a planner option; expected among {', '.join(sorted(known))}."
            )
    try:
        check_planner_options(**options)
    except ValueError as err:
        raise ValueError(f"planner.{err}") from None
    return options


def check_closed_loop_options(
    env: str = "lunar_lander",
    *,
    episodes: int = 4,
    seed: int = 1_000_000,
    planner: Mapping[str, Any] | None = None,
    max_steps: int | None = None,
    score: str = "return",
    maximize: bool = True,
    sample: bool = False,
    operator: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> Environment:
    """Checks the options of :class:`ClosedLoopScore`; returns the environment's registry entry.

    The training command runs it on the ``meta_objective.*`` keys before anything is
    collected (the key is then prefixed: ``meta_objective.episodes: ...``).

    Raises:
        ValueError: one line that starts with the option's name, e.g.
            ``"episodes: expected an integer >= 1, got 0."``.

    Examples:
        >>> check_closed_loop_options("predator_prey", episodes=2).planned_group
        'adversary'
        >>> check_closed_loop_options("predator_prey", episodes=0)
        Traceback (most recent call last):
        ...
        ValueError: episodes: expected an integer >= 1, got 0.
        >>> check_closed_loop_options("lunar_lander", score="captures")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: score: expected a closed-loop metric of lunar_lander (...), got 'captures'.
    """
    try:
        environment = get_environment(env)
    except KeyError as err:
        raise ValueError(f"env: {err.args[0]}.") from None
    if not environment.reward:
        raise ValueError(
            f"env: {env} has no planning reward in the environment registry "
            "(torchrl_bv.environments), so a model cannot plan in it; closed-loop "
            "meta-objectives need one."
        )
    if not is_int(episodes) or episodes < 1:
        raise ValueError(f"episodes: expected an integer >= 1, got {episodes!r}.")
    if not is_int(seed) or not 0 <= seed <= SEED_MAX:
        raise ValueError(f"seed: expected an integer in [0, 2**64 - 1], got {seed!r}.")
    if max_steps is not None and (not is_int(max_steps) or max_steps < 1):
        raise ValueError(f"max_steps: expected null or an integer >= 1, got {max_steps!r}.")
    metrics = [m.key for m in environment.metrics]
    if score not in metrics:
        raise ValueError(
            f"score: expected a closed-loop metric of {env} ({', '.join(metrics)}), got {score!r}."
        )
    for key, value in (("maximize", maximize), ("sample", sample)):
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}.")
    for key, value in (("operator", operator), ("env_kwargs", env_kwargs)):
        if value is not None and not isinstance(value, Mapping):
            raise ValueError(f"{key}: expected a mapping or null, got {value!r}.")
    changed = environment.non_default_options(env_kwargs)
    if changed:
        raise ValueError(
            f"env_kwargs: closed-loop episodes run in the reference {env} world with its "
            "default options (the planning reward reads that observation layout); got "
            f"non-default options {changed}."
        )
    _planner_options(planner)
    return environment


def _forked_rng(device: torch.device) -> Any:
    """A context that restores torch's CPU (and ``device``'s) random state on exit."""
    if device.type == "cpu":
        return torch.random.fork_rng(devices=[])
    index = device.index
    if index is None:
        index = getattr(torch, device.type).current_device()
    return torch.random.fork_rng(devices=[index], device_type=device.type)


class ClosedLoopScore:
    """Meta-objective: minus the mean score of seeded MPC episodes in the real environment.

    ``value = -(1/K) sum_i score_i`` over the ``K = episodes`` episodes of the current round
    (``maximize=False``: ``+mean``, for a score where lower is better, e.g.
    ``final_distance``); a flag (``success``, ``capture``) counts as 0/1, so its mean is
    the rate. With the defaults, the negated mean return: LunarLander's return, or for
    predator-prey one predator's return, which is 10 per predator-prey contact, i.e.
    ``10 x captures``. See the module docstring for the seeds and the cost.

    Args:
        env: the registry name of the environment (the recipe's ``env``); it must have a
            planning reward.

    Keyword Args:
        episodes: ``K`` >= 1, episodes per twin and round.
        seed: episode ``i`` of round ``r`` starts from ``seed + r * episodes + i``.
            Defaults to ``1_000_000`` (far from ``torchrl-bv evaluate``'s default seeds
            ``1000 + i``, so training does not select models on the evaluation's episodes).
        planner: options of :func:`~torchrl_bv.envs.make_planner` plus its ``name``, over
            :data:`DEFAULT_PLANNER`.
        max_steps: steps per episode at most; ``None``: the environment's own limit
            (LunarLander 1000, predator-prey 25).
        score: the key of the episode record (the registry's closed-loop metrics, e.g.
            ``return``, ``success``, ``captures``) averaged over the episodes.
        maximize: whether a higher score is better (then negated). Defaults to ``True``.
        sample: imagine with samples of the predicted Gaussian instead of its mean.
        operator: the scripted partner's settings (predator-prey: the run's
            ``dataset.operator``); ignored by environments without a partner.
        env_kwargs: the run's world options (``dataset.env_kwargs``); non-default ones are
            refused, as by ``torchrl-bv evaluate``.

    Attributes:
        round: the index of the current round (:meth:`begin_round`).
        env_steps: real-environment steps run so far (all calls).
        planning_cpu_seconds: CPU seconds of planning so far (all calls).
        last_records: the episode records of the last call (``evaluation.json``'s form).

    Raises:
        ValueError: an option out of range (:func:`check_closed_loop_options`).

    Examples:
        >>> from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
        >>> def group(name, obs, agents):
        ...     return GaussianWorldModel(obs, 5, group=name, n_agents=agents,
        ...                               discrete_actions=True, hidden_sizes=(8,))
        >>> model = MultiGroupWorldModel(
        ...     {"adversary": group("adversary", 16, 3), "agent": group("agent", 14, 1)})
        >>> score = ClosedLoopScore("predator_prey", episodes=2, max_steps=3,
        ...                         planner={"horizon": 2, "population": 8, "elites": 2})
        >>> score.begin_round(5)
        >>> score.episode_seeds()
        [1000010, 1000011]
        >>> value = score(model, None)  # the data are not used
        >>> value == -sum(r["return"] for r in score.last_records) / 2
        True
        >>> score(model, None) == value  # the same round, the same episodes
        True
        >>> score.stats()  # doctest: +ELLIPSIS
        {'meta_env_steps': 12.0, 'meta_planning_seconds': ...}
        >>> score.stats()["meta_env_steps"]  # the cost since the previous stats()
        0.0
    """

    def __init__(
        self,
        env: str = "lunar_lander",
        *,
        episodes: int = 4,
        seed: int = 1_000_000,
        planner: Mapping[str, Any] | None = None,
        max_steps: int | None = None,
        score: str = "return",
        maximize: bool = True,
        sample: bool = False,
        operator: Mapping[str, Any] | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        self.environment = check_closed_loop_options(
            env,
            episodes=episodes,
            seed=seed,
            planner=planner,
            max_steps=max_steps,
            score=score,
            maximize=maximize,
            sample=sample,
            operator=operator,
            env_kwargs=env_kwargs,
        )
        self.env = env
        self.episodes = episodes
        self.seed = seed
        self.planner = _planner_options(planner)
        limit = self.environment.max_steps
        self.max_steps = limit if max_steps is None else min(max_steps, limit or max_steps)
        self.score = score
        self.maximize = maximize
        self.sample = sample
        self.operator = None if operator is None else dict(operator)
        self.round = 0
        self.env_steps = 0
        self.planning_cpu_seconds = 0.0
        self.last_records: list[dict[str, Any]] = []
        self._reported = (0, 0.0)
        self._real_env: Any = None
        self._cache: tuple[Any, ...] | None = None

    # ------------------------------------------------------------------ rounds
    def begin_round(self, index: int) -> None:
        """Meta round ``index`` begins: the following calls fly its episodes."""
        if not is_int(index) or index < 0:
            raise ValueError(f"index: expected an integer >= 0, got {index!r}")
        self.round = index

    def episode_seeds(self, index: int | None = None) -> list[int]:
        """The seeds of round ``index``'s episodes (default: the current round).

        Raises:
            ValueError: a seed beyond ``2**64 - 1``.
        """
        index = self.round if index is None else index
        first = self.seed + index * self.episodes
        if first + self.episodes - 1 > SEED_MAX:
            raise ValueError(
                f"seed: round {index}'s episode seeds exceed 2**64 - 1; lower the seed."
            )
        return [first + i for i in range(self.episodes)]

    # ------------------------------------------------------------------ scoring
    def _policy(self, world_model: nn.Module) -> tuple[Any, Any]:
        """(policy, MPCPolicy) for ``world_model``, rebuilt only for another model."""
        param = next(world_model.parameters())
        key = (param.device, param.dtype)
        cache = self._cache
        if cache is None or cache[0] is not world_model or cache[1] != key:
            policy, mpc = self.environment.mpc_policy(
                world_model, self.planner, sample=self.sample, operator_config=self.operator
            )
            cache = self._cache = (world_model, key, policy, mpc)
        return cache[2], cache[3]

    def run_episodes(self, world_model: nn.Module) -> list[dict[str, Any]]:
        """Flies the current round's episodes with ``world_model``; returns their records.

        Each record is the one ``torchrl-bv evaluate`` writes (the registry's score of the
        episode plus its planning time, :func:`~torchrl_bv.envs.episodes.scored_episode`).
        """
        from torchrl_bv.envs.episodes import scored_episode

        if self._real_env is None:
            self._real_env = self.environment.make_real_env()
        policy, mpc = self._policy(world_model)
        records = []
        with _forked_rng(next(world_model.parameters()).device):
            for i, seed in enumerate(self.episode_seeds()):
                rollout, record = scored_episode(
                    self.environment,
                    self._real_env,
                    policy,
                    seed=seed,
                    max_steps=self.max_steps,
                    episode=i,
                    mpc=mpc,
                )
                self.env_steps += int(rollout.shape[0])
                self.planning_cpu_seconds += float(record["planning_cpu_seconds"])
                records.append(record)
        self.last_records = records
        return records

    def __call__(self, world_model: nn.Module, data: TensorDictBase | None = None) -> float:
        """Minus the mean score of this round's episodes (``data`` is not used)."""
        records = self.run_episodes(world_model)
        values = []
        for record in records:
            value = record.get(self.score)
            if value is None:
                raise ValueError(
                    f"score: {self.score!r} is undefined in the episode of seed "
                    f"{record['seed']}; choose a score that every episode has (e.g. return)."
                )
            values.append(float(value))
        mean = math.fsum(values) / len(values)
        return 0.0 - mean if self.maximize else mean  # 0.0 - x: no -0.0

    # ------------------------------------------------------------------ bookkeeping
    def stats(self) -> dict[str, float]:
        """The cost since the previous call: real steps and planning CPU seconds.

        Keys ``meta_env_steps`` and ``meta_planning_seconds`` (:data:`~torchrl_bv.names.LOG_KEYS`);
        the trainers merge them into their epoch statistics.
        """
        steps, seconds = self._reported
        self._reported = (self.env_steps, self.planning_cpu_seconds)
        return {
            LOG_KEYS.meta_env_steps: float(self.env_steps - steps),
            LOG_KEYS.meta_planning_seconds: self.planning_cpu_seconds - seconds,
        }

    def close(self) -> None:
        """Closes the real environment (a later call makes a new one)."""
        if self._real_env is not None:
            self._real_env.close()
            self._real_env = None
        self._cache = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_real_env"] = state["_cache"] = None  # rebuilt on use
        return state

    def __repr__(self) -> str:
        sign = "-" if self.maximize else "+"
        return (
            f"ClosedLoopScore(env={self.env!r}, episodes={self.episodes}, seed={self.seed}, "
            f"max_steps={self.max_steps}, score={sign}{self.score}, planner={self.planner}, "
            f"sample={self.sample}; real episodes, the data are not used)"
        )
