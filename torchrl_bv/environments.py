"""The registry of supported environments: every list and dispatch derives from it.

One :class:`Environment` per environment holds everything the package asks of it:

- collection: its collection function and operators (``torchrl-bv collect ENV``, the
  collection of a recipe's dataset) and its dataset schema (``data.schema.ENV_SCHEMAS`` is
  this registry's view of the schemas);
- planning and closed-loop evaluation (``torchrl-bv evaluate``, ``torchrl-bv report``): the
  real environment, its step limit, the reward and termination computed from imagined
  states, the group of the model a planner acts for (the others keep the scripted
  operator of the data), the scoring of an episode, the closed-loop metrics (which are
  rates, which are drawn) and the yardsticks (policies without a model).

The command line's choices, the configuration checks (``env=...``), ``evaluate`` and
``report`` all read :data:`ENVIRONMENTS`. Code is named by ``"module:attr"`` strings and
imported on first use, so this module imports nothing heavy (no torch): the command line
and the report can read it before (or without) loading torch.

Every collection function takes the same keywords (``size``, ``seed``, ``operator``,
``operator_config``, ``env_kwargs``, ``num_envs``, ``overwrite``, ``progress``) and refuses,
with one line, those its environment has no use for. ``docs/extending.md`` lists what a
new environment needs.

Examples:
    >>> ENV_NAMES
    ('lunar_lander', 'predator_prey')
    >>> pp = get_environment("predator_prey")
    >>> pp.operators, pp.max_steps, pp.yardstick_names
    (('scripted',), 25, ('heuristic', 'random'))
    >>> [m.summary_key for m in pp.metrics if m.rate]
    ['capture_rate', 'timeout_rate']
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ENVIRONMENTS",
    "ENV_NAMES",
    "YARDSTICKS",
    "Environment",
    "Metric",
    "get_environment",
    "resolve",
]


def resolve(reference: str) -> Any:
    """The object a ``"module:attr"`` reference names (the module is imported on first use).

    Examples:
        >>> resolve("torchrl_bv.names:EVALUATION_FILE")
        'evaluation.json'
    """
    module, _, attr = reference.partition(":")
    if not module or not attr:
        raise ValueError(f"expected a 'module:attr' reference, got {reference!r}.")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class Metric:
    """One closed-loop metric: a key of every episode record of ``evaluation.json``.

    Attributes:
        key: the episode record's key (written by the environment's ``scorer``).
        title: its column title in the report.
        rate: ``True`` for a flag per episode, summarised as the fraction of episodes
            (``f"{key}_rate"``); ``False`` for a number, summarised by its mean
            (``f"{key}_mean"``, episodes where it is ``None`` left out).
        figure: whether the report's closed-loop figure has a panel for it.
        unit: the axis label of its panel (``""``: the report's default, "fraction of
            episodes" for a rate, "steps" for a key with "step" in it, "summed reward"
            otherwise).

    Examples:
        >>> Metric("timeout", "timeout", rate=True).summary_key
        'timeout_rate'
        >>> Metric("return", "return").summary_key
        'return_mean'
    """

    key: str
    title: str
    rate: bool = False
    figure: bool = False
    unit: str = ""

    @property
    def summary_key(self) -> str:
        """The key of ``evaluation.json``'s ``summary`` that holds its mean over episodes."""
        return f"{self.key}_rate" if self.rate else f"{self.key}_mean"


@dataclass(frozen=True)
class Environment:
    """One supported environment (``"module:attr"`` strings are imported on first use).

    Attributes:
        name: short name used by recipes and the command line.
        collector: ``"module:function"`` of its collection function.
        operators: who can produce its actions (the first is the default).
        schema: ``"module:attr"`` of its :class:`~torchrl_bv.data.schema.EnvSchema` (the
            tensors a dataset holds).
        real_env: ``"module:function"``, ``() -> EnvBase``: the real environment that
            closed-loop episodes run in.
        max_steps: the real environment's own step limit per episode.
        reward: ``"module:Class"`` of the reward computed from imagined transitions
            (built without arguments; a :data:`~torchrl_bv.envs.RewardFn`).
        termination: ``"module:Class"`` of the termination from imagined transitions, or
            ``None`` (imagined episodes never end).
        action_bounds: bounds of a continuous action, which planners clip to.
        planned_group: the group of a multi-group world model that a planner acts for
            (``None``: the model has one group and the planner acts for it).
        partner: ``"module:function"``, ``(operator_config) -> policy``: with a
            ``planned_group``, the scripted operator of the data (built with the run's
            ``dataset.operator``) that writes every group's action before the planner
            overwrites its group's.
        scorer: ``"module:function"``, ``(episode) -> dict``: the record of one real
            episode, the keys of :attr:`metrics` included.
        metrics: the closed-loop metrics of an episode (report columns, in order).
        yardsticks: yardstick name -> ``"module:function"``, ``(real env) -> policy``.
    """

    name: str
    collector: str
    operators: tuple[str, ...] = ("scripted",)
    schema: str = ""
    real_env: str = ""
    max_steps: int = 0
    reward: str = ""
    termination: str | None = None
    action_bounds: tuple[float, float] | None = None
    planned_group: str | None = None
    partner: str | None = None
    scorer: str = ""
    metrics: tuple[Metric, ...] = ()
    yardsticks: Mapping[str, str] = field(default_factory=dict)

    @property
    def yardstick_names(self) -> tuple[str, ...]:
        """The names of its yardsticks."""
        return tuple(self.yardsticks)

    def collect(self, out_dir: str | Path, **kwargs: Any) -> Path:
        """Collects a dataset into ``out_dir`` (keywords of the module docstring)."""
        return resolve(self.collector)(out_dir, **kwargs)

    def get_schema(self) -> Any:
        """Its :class:`~torchrl_bv.data.schema.EnvSchema`."""
        return resolve(self.schema)

    def make_real_env(self) -> Any:
        """A new real environment (a torchrl ``EnvBase``); close it after use."""
        return resolve(self.real_env)()

    def model_env(self, world_model: Any, *, sample: bool = False) -> Any:
        """The world model as a :class:`~torchrl_bv.envs.ModelEnv` with this task's reward.

        With a :attr:`planned_group` the model is that group's (``world_model.groups``).
        """
        from torchrl_bv.envs import ModelEnv

        group = self.planned_group
        model = world_model if group is None else world_model.groups[group]
        termination = None if self.termination is None else resolve(self.termination)()
        return ModelEnv(
            model,
            resolve(self.reward)(),
            termination,
            sample=sample,
            action_bounds=self.action_bounds,
        )

    def planning_policy(self, mpc: Any, operator_config: Mapping[str, Any] | None = None) -> Any:
        """The policy of the real environment around a planner's ``mpc`` policy.

        ``mpc`` itself, or with a :attr:`planned_group` the :attr:`partner` (built with
        ``operator_config``, the run's ``dataset.operator``) followed by ``mpc``.
        """
        if self.partner is None:
            return mpc
        from tensordict.nn import TensorDictSequential

        return TensorDictSequential(resolve(self.partner)(operator_config), mpc)

    def mpc_policy(
        self,
        world_model: Any,
        planner: Mapping[str, Any],
        *,
        sample: bool = False,
        operator_config: Mapping[str, Any] | None = None,
    ) -> tuple[Any, Any]:
        """(the real environment's policy, the :class:`~torchrl_bv.envs.MPCPolicy` in it).

        A planner (``planner``: its ``name`` and the keywords of
        :func:`~torchrl_bv.envs.make_planner`) on :meth:`model_env` of ``world_model``, as
        :meth:`planning_policy` (``operator_config``: the run's ``dataset.operator``). What
        ``torchrl-bv evaluate`` and :class:`~torchrl_bv.meta.ClosedLoopScore` fly.
        """
        from torchrl_bv.envs import MPCPolicy, make_planner

        options = dict(planner)
        name = options.pop("name", "cem")
        mpc = MPCPolicy(make_planner(self.model_env(world_model, sample=sample), name, **options))
        return self.planning_policy(mpc, operator_config or None), mpc

    def non_default_options(self, env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
        """The entries of ``env_kwargs`` that differ from the schema's default options.

        The planning reward reads the default observation layout, so a model trained on
        other options cannot be planned with in the real environment.

        Examples:
            >>> pp = get_environment("predator_prey")
            >>> pp.non_default_options({"radius": None, "knn_mode": "compact"})
            {'knn_mode': 'compact'}
        """
        defaults = self.get_schema().default_kwargs
        return {k: v for k, v in (env_kwargs or {}).items() if defaults.get(k, object()) != v}

    def score(self, episode: Any) -> dict[str, Any]:
        """The record of one real episode (:attr:`scorer`)."""
        return resolve(self.scorer)(episode)

    def yardstick(self, name: str, env: Any) -> Any:
        """The yardstick policy ``name`` for the real environment ``env``.

        Raises:
            KeyError: with a message listing its yardsticks.
        """
        try:
            factory = self.yardsticks[name]
        except KeyError:
            raise KeyError(
                f"unknown yardstick {name!r} of {self.name}; expected one of "
                f"{', '.join(self.yardsticks)}"
            ) from None
        return resolve(factory)(env)


_EPISODES = "torchrl_bv.envs.episodes"
ENVIRONMENTS: dict[str, Environment] = {
    env.name: env
    for env in (
        Environment(
            "lunar_lander",
            "torchrl_bv.data.collect:collect_lunar_lander",
            operators=("scripted", "keyboard"),
            schema="torchrl_bv.data.schema:LUNAR_LANDER_SCHEMA",
            real_env=f"{_EPISODES}:make_lunar_lander",
            max_steps=1000,
            reward="torchrl_bv.envs.lunar_lander:LunarLanderReward",
            termination="torchrl_bv.envs.lunar_lander:LunarLanderTermination",
            action_bounds=(-1.0, 1.0),
            scorer=f"{_EPISODES}:lunar_lander_metrics",
            metrics=(
                Metric("success", "success", rate=True, figure=True),
                Metric("crashed", "crash", rate=True, figure=True),
                Metric("out_of_bounds", "out of bounds", rate=True, figure=True),
                Metric("timeout", "timeout", rate=True, figure=True),
                Metric("return", "return", figure=True),
                # graded outcome (issue #18: no model lands, success carries no information)
                Metric("final_distance", "distance to pad", figure=True, unit="state units"),
                Metric("final_speed", "final speed", figure=True, unit="state units"),
                Metric("air_steps", "steps to leg contact", figure=True, unit="steps"),
                Metric("steps", "steps"),
            ),
            yardsticks={
                "heuristic": f"{_EPISODES}:heuristic_pilot",
                "random": f"{_EPISODES}:random_actions",
            },
        ),
        Environment(
            "predator_prey",
            "torchrl_bv.data.collect:collect_predator_prey",
            schema="torchrl_bv.data.schema:PREDATOR_PREY_SCHEMA",
            real_env="torchrl_bv.data.collect:make_predator_prey_env",
            max_steps=25,
            reward="torchrl_bv.envs.pursuit:PursuitReward",
            planned_group="adversary",
            partner=f"{_EPISODES}:scripted_controller",
            scorer=f"{_EPISODES}:predator_prey_metrics",
            metrics=(
                Metric("capture", "capture", rate=True, figure=True),
                Metric("capture_step", "first capture step", figure=True),
                Metric("captures", "captures"),
                Metric("timeout", "timeout", rate=True),
                Metric("return", "return", figure=True),
            ),
            yardsticks={
                "heuristic": f"{_EPISODES}:scripted_predators",
                "random": f"{_EPISODES}:random_predators",
            },
        ),
    )
}
ENV_NAMES: tuple[str, ...] = tuple(ENVIRONMENTS)
#: Every yardstick name of the registered environments (``evaluate``'s ``yardsticks=``).
YARDSTICKS: tuple[str, ...] = tuple(
    dict.fromkeys(name for env in ENVIRONMENTS.values() for name in env.yardsticks)
)


def get_environment(name: str) -> Environment:
    """The registered environment ``name``.

    Raises:
        KeyError: with a message listing the registered names.
    """
    try:
        return ENVIRONMENTS[name]
    except KeyError:
        raise KeyError(
            f"unknown environment {name!r}; expected one of {', '.join(ENV_NAMES)}"
        ) from None
