"""A trained world model as a batched torchrl environment, for planning (imagined rollouts)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_bv._checks import is_int, is_real
from torchrl_bv._compile import NOT_COMPILED, LazyCompiled

__all__ = ["ModelEnv", "RewardFn", "TerminationFn", "check_particles", "lower_tail_weights"]

#: ``reward(transition) -> Tensor[*B, 1]``: ``transition`` holds the current observation,
#: the action and the predicted ``("next", observation)`` under the world model's keys
#: (the dataset layout of ``docs/architecture.md``, section 1). It is called after the
#: termination, on the same transition, which the termination may have annotated (e.g.
#: :class:`~torchrl_bv.envs.LunarLanderTermination` writes why the episode ended).
RewardFn = Callable[[TensorDictBase], torch.Tensor]
#: ``termination(transition) -> BoolTensor[*B, 1]``, read like :data:`RewardFn`.
TerminationFn = Callable[[TensorDictBase], torch.Tensor]


class _ImaginedStep(TensorDictModuleBase):
    """``(observation, action) -> (next observation, reward, terminated, done)`` of one step.

    The ``world_model`` of :class:`ModelEnv`'s torchrl base class: its ``_step`` calls it
    on the input TensorDict and keeps the observation, reward and done entries.
    """

    def __init__(self, env: ModelEnv) -> None:
        super().__init__()
        self._env = [env]  # not a submodule: the env owns the world model
        keys = env.tensor_keys
        self.in_keys = [env.observation_key, keys.action]
        self.out_keys = [env.observation_key, keys.reward, keys.terminated, keys.done]

    def step_tensors(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(next observation, reward, terminated)`` of ``tensordict``; counts the call."""
        env = self._env[0]
        env.model_calls += 1
        env.model_samples += tensordict.batch_size.numel()
        compiled = env._compiled_step
        if compiled is not None:  # the same step, through torch.compile
            out = compiled.compiled_call(
                tensordict.get(env.observation_key),
                tensordict.get(env.tensor_keys.action),
                env._noise(tensordict),
            )
            if out is not NOT_COMPILED:
                return out
        return env.imagine(tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        env = self._env[0]
        keys = env.tensor_keys
        next_obs, reward, terminated = self.step_tensors(tensordict)
        tensordict.set(env.observation_key, next_obs)
        tensordict.set(keys.reward, reward)
        tensordict.set(keys.terminated, terminated)
        tensordict.set(keys.done, terminated.clone())
        return tensordict


class ModelEnv(ModelBasedEnvBase):
    """A world model as a torchrl environment: batched imagined steps on its device and dtype.

    One step predicts the next observation from the observation and the action (the mean of
    the predicted Gaussian, or a sample with ``sample=True``), then computes the reward and
    the termination from the transition with the functions given. The environment is a
    :class:`~torchrl.envs.model_based.ModelBasedEnvBase`: it accepts any batch size (every
    entry of the batch is one imagined trajectory), so torchrl's planners
    (:class:`~torchrl.modules.CEMPlanner`, :class:`~torchrl.modules.MPPIPlanner`) roll out
    their whole population with one model call per step. :attr:`model_calls` counts the
    imagined steps (one model call each) and :attr:`model_samples` the transitions predicted.

    **Particles (PETS).** With ``particles=P > 1``, :meth:`rollout` (what the planners
    call) imagines ``P`` sampled trajectories per batch entry (candidate) in one batch of
    ``[*B, P]`` (one model call per step, ``P`` times the samples), every particle playing
    the candidate's actions and stepping with a sample of the predicted Gaussian, and
    returns one trajectory per candidate whose reward sums to the particles' mean return,
    or with ``risk_q=q < 1`` to the mean of its worst ``q``-fraction (the CVaR of the
    return, :func:`lower_tail_weights`), so the unmodified planners rank candidates by it.
    ``particles=1`` (the default) is the plain environment.

    The model must have one agent group (a :class:`~torchrl_bv.modules.GaussianWorldModel`,
    or any :class:`~torchrl_bv.modules.ProbabilisticWorldModel` with one group); plan for one
    group of a :class:`~torchrl_bv.modules.MultiGroupWorldModel` by passing that group's
    model (``model.groups["adversary"]``). torchrl's planners write the root ``"action"``
    key, so the environment's action is ``"action"`` whatever the model's action key is:

    - continuous actions: ``"action"`` is the model's action (flattened for a group of
      agents), bounded by ``action_bounds`` when given (the planners clip their samples);
    - discrete actions (``discrete_actions=True`` on the model): ``"action"`` holds one
      unbounded *score* per move and agent, flat (``[A * n]``: torchrl's planners need a 1-D
      action), and each agent's move is the argmax of its scores, an index under the
      model's own action key, as in the datasets.

    Args:
        world_model (nn.Module): the trained model (one group).
        reward (callable): :data:`RewardFn`, e.g.
            :class:`~torchrl_bv.envs.LunarLanderReward`.
        termination (callable, optional): :data:`TerminationFn`; ``None`` never terminates.

    Keyword Args:
        sample (bool): step with a sample of the predicted Gaussian instead of its mean.
            Defaults to ``False`` (the mean).
        action_bounds (tuple of float, optional): ``(low, high)`` of continuous actions.
        observation_shape (tuple of int, optional): one observation's shape; defaults to
            ``(n_agents, observation_dim)`` or ``(observation_dim,)`` of the model.
        action_shape (tuple of int, optional): shape of the model's action; defaults to
            ``(n_agents, action_dim)`` or ``(action_dim,)`` of the model. The environment's
            ``"action"`` is that shape flattened (torchrl's planners need a 1-D action).
        start_states (TensorDictBase, optional): observations ``[N]`` that :meth:`reset`
            draws from when it is not given the start observation.
        batch_size (torch.Size, optional): the environment's batch size (``reset`` without a
            TensorDict returns that many start states). Defaults to ``[]``.
        particles (int): sampled trajectories per candidate in :meth:`rollout`, ``>= 1``;
            above 1 every imagined step samples, whatever ``sample`` says. Defaults to ``1``.
        risk_q (float): with ``particles > 1``, a candidate's return is the mean of its
            particles' worst ``risk_q``-fraction, in ``(0, 1]``; ``1`` (the default) is the
            particles' mean. No effect with one particle.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
        >>> env = ModelEnv(model, lambda t: -t["next", "observation"].norm(dim=-1, keepdim=True),
        ...                action_bounds=(-1.0, 1.0))
        >>> start = TensorDict(observation=torch.zeros(5, 3), batch_size=[5])
        >>> rollout = env.rollout(4, tensordict=env.reset(start), auto_reset=False)
        >>> rollout["next", "reward"].shape  # 5 imagined trajectories of 4 steps
        torch.Size([5, 4, 1])
        >>> obs, action = rollout["observation"][:, 0], rollout["action"][:, 0]
        >>> torch.equal(rollout["next", "observation"][:, 0], model.predict(obs, action)[0])
        True

        Ten particles per trajectory, scored by the mean of the worst 20% of their returns:

        >>> risky = ModelEnv(model, env.reward_fn, action_bounds=(-1.0, 1.0), particles=10,
        ...                  risk_q=0.2)
        >>> rollout = risky.rollout(4, tensordict=risky.reset(start), auto_reset=False)
        >>> rollout["next", "reward"].shape, rollout["particles"].batch_size  # [K, T], [K, T, P]
        (torch.Size([5, 4, 1]), torch.Size([5, 4, 10]))
        >>> returns = rollout["particles", "next", "reward"].sum(1)  # [K, P, 1]
        >>> worst_two = returns.squeeze(-1).sort(-1).values[:, :2].mean(-1)
        >>> torch.allclose(rollout["next", "reward"].sum((1, 2)), worst_two)
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the environment writes besides the model's observation.

        Attributes:
            action (NestedKey): the planners' action. Defaults to ``"action"`` (torchrl's
                planners write that key; change it only for your own planner).
            reward (NestedKey): the reward. Defaults to ``"reward"``.
            terminated (NestedKey): the termination flag. Defaults to ``"terminated"``.
            done (NestedKey): done (= terminated: an imagined episode is never truncated).
                Defaults to ``"done"``.
            particles (NestedKey): in a particle :meth:`ModelEnv.rollout`, the particles'
                own transitions, ``[*B, T, P]``. Defaults to ``"particles"``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        done: NestedKey = "done"
        particles: NestedKey = "particles"

    def __init__(
        self,
        world_model: torch.nn.Module,
        reward: RewardFn,
        termination: TerminationFn | None = None,
        *,
        sample: bool = False,
        action_bounds: tuple[float, float] | None = None,
        observation_shape: tuple[int, ...] | None = None,
        action_shape: tuple[int, ...] | None = None,
        start_states: TensorDictBase | None = None,
        batch_size: torch.Size | None = None,
        particles: int = 1,
        risk_q: float = 1.0,
    ) -> None:
        submodels = getattr(world_model, "submodels", None)
        groups = list(submodels()) if callable(submodels) else []
        if len(groups) != 1:
            raise ValueError(
                "world_model must be a world model with one agent group (e.g. a "
                "GaussianWorldModel; for a MultiGroupWorldModel pass the group to plan for, "
                f"model.groups[name]), got {type(world_model).__name__} with "
                f"{len(groups)} groups."
            )
        if not callable(reward):
            raise ValueError(f"reward must be callable, got {type(reward).__name__}.")
        if termination is not None and not callable(termination):
            raise ValueError(
                f"termination must be callable or None, got {type(termination).__name__}."
            )
        if not isinstance(sample, bool):
            raise ValueError(f"sample must be a bool, got {sample!r}.")
        check_particles(particles, risk_q)
        group = groups[0]
        discrete = bool(getattr(group, "discrete_actions", False))
        if action_bounds is not None:
            if discrete:
                raise ValueError(
                    "action_bounds is for continuous actions; the model's are discrete."
                )
            low, high = (float(b) for b in action_bounds)
            if not low < high:
                raise ValueError(
                    f"action_bounds must be (low, high) with low < high, got {action_bounds!r}."
                )
        observation_shape = _shape("observation_shape", observation_shape, group, "observation_dim")
        # torchrl's planners index their candidate and time dims from the end assuming a
        # 1-D action (CEMPlanner's K_DIM = len(action_spec.shape) - 4), so the action of a
        # group of agents is flat, [A * n], and is reshaped to [A, n] for the model.
        model_action_shape = _shape("action_shape", action_shape, group, "action_dim")
        action_shape = (math.prod(model_action_shape),)
        tensor = next(iter(world_model.parameters()), None)
        if tensor is None:
            tensor = next(iter(world_model.buffers()), torch.zeros(()))
        super().__init__(_Placeholder(), device=tensor.device, batch_size=batch_size)
        self.dtype = tensor.dtype
        self._tensor_keys = self._AcceptedKeys()
        self._group = group
        self.model = world_model
        self.reward_fn = reward
        self.termination_fn = termination
        self.sample = sample
        self.discrete_actions = discrete
        self.observation_shape = observation_shape
        self.model_action_shape = model_action_shape
        self.start_states = start_states
        self.particles = particles
        self.risk_q = float(risk_q)
        self.__dict__["_compiled_step"] = None  # set by compile()
        self.model_calls = 0  # imagined steps taken (one model call each), for cost accounting
        self.model_samples = 0  # transitions predicted by those calls
        self.world_model = _ImaginedStep(self)
        self._make_specs(observation_shape, action_shape, action_bounds)

    # ------------------------------------------------------------------ keys
    @property
    def tensor_keys(self) -> _AcceptedKeys:
        """The keys the environment writes besides the observation (see :meth:`set_keys`)."""
        return self._tensor_keys

    def set_keys(self, **kwargs: NestedKey) -> ModelEnv:
        """Renames the action, reward, terminated or done key; returns ``self``.

        Raises:
            ValueError: for a name that is not a field of ``_AcceptedKeys``.
        """
        accepted = {f.name for f in fields(self._AcceptedKeys)}
        unknown = set(kwargs) - accepted
        if unknown:
            raise ValueError(
                f"{sorted(unknown)} are not accepted keys; accepted keys are {sorted(accepted)}."
            )
        for name, value in kwargs.items():
            setattr(self._tensor_keys, name, value)
        self.world_model = _ImaginedStep(self)
        self._make_specs(self.observation_shape, self._action_shape, self._action_bounds)
        return self

    @property
    def observation_key(self) -> NestedKey:
        """The world model's observation key, the environment's only observation."""
        return self._group.tensor_keys.observation

    @property
    def model_action_key(self) -> NestedKey:
        """The world model's action key (where :meth:`transition` puts the action)."""
        return self._group.tensor_keys.action

    def _make_specs(
        self,
        observation_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        action_bounds: tuple[float, float] | None,
    ) -> None:
        self._action_shape, self._action_bounds = action_shape, action_bounds
        keys, batch = self._tensor_keys, self.batch_size
        spec = {"device": self.device, "dtype": self.dtype}
        self.observation_spec = Composite(
            {self.observation_key: Unbounded((*batch, *observation_shape), **spec)},
            shape=batch,
        )
        if action_bounds is None:
            action = Unbounded((*batch, *action_shape), **spec)
        else:
            action = Bounded(*action_bounds, (*batch, *action_shape), **spec)
        self.full_action_spec = Composite({keys.action: action}, shape=batch)
        self.full_reward_spec = Composite(
            {keys.reward: Unbounded((*batch, 1), **spec)}, shape=batch
        )
        flag = Categorical(2, (*batch, 1), dtype=torch.bool, device=self.device)
        self.full_done_spec = Composite(
            {keys.done: flag.clone(), keys.terminated: flag.clone()}, shape=batch
        )

    # ------------------------------------------------------------- stepping
    def model_action(self, action: torch.Tensor) -> torch.Tensor:
        """The model's action for the environment's flat ``action`` (argmax index if discrete).

        Examples:
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> group = GaussianWorldModel(16, 5, group="adversary", n_agents=3,
            ...                            discrete_actions=True, hidden_sizes=(8,))
            >>> env = ModelEnv(group, lambda t: t["next", "adversary", "observation"][..., :1, 0])
            >>> scores = torch.zeros(15); scores[[4, 5 + 1, 10 + 3]] = 1.0  # up, left, down
            >>> env.model_action(scores)
            tensor([4, 1, 3])
        """
        action = action.reshape(*action.shape[:-1], *self.model_action_shape)
        return action.argmax(-1) if self.discrete_actions else action

    @torch.no_grad()
    def predict(
        self, transition: TensorDictBase, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The next observation: the predicted mean, or a sample (:attr:`samples`).

        Uses the model's ``predict(observation, action) -> (loc, scale)`` when it has one
        (:class:`~torchrl_bv.modules.GaussianWorldModel`), else its ``get_dist``. A sample
        is ``loc + scale * noise``, with ``noise`` drawn by ``torch.randn_like(loc)`` unless
        given (the compiled step draws it outside the graph, from the same generator).
        """
        group = self._group
        keys = group.tensor_keys
        if hasattr(group, "predict"):
            obs, action = transition.get(keys.observation), transition.get(keys.action)
            loc, scale = group.predict(obs, action)
            if not self.samples:
                return loc
            return loc + scale * (torch.randn_like(loc) if noise is None else noise)
        dist = group.get_dist(transition)
        return dist.sample() if self.samples else dist.mean

    @property
    def samples(self) -> bool:
        """Whether an imagined step samples: ``sample=True``, or more than one particle."""
        return self.sample or self.particles > 1

    def transition(
        self, tensordict: TensorDictBase, noise: torch.Tensor | None = None
    ) -> TensorDictBase:
        """The imagined transition from ``tensordict`` (observation and ``"action"``).

        Returns a TensorDict in the dataset layout, as the reward and termination read it:
        the observation, the model's action (an index for discrete actions) and the
        predicted ``("next", observation)`` (``noise``: see :meth:`predict`).
        """
        obs_key = self.observation_key
        transition = TensorDict(
            {
                obs_key: tensordict.get(obs_key),
                self.model_action_key: self.model_action(tensordict.get(self._tensor_keys.action)),
            },
            batch_size=tensordict.batch_size,
            device=tensordict.device,
        )
        transition.set(("next", obs_key), self.predict(transition, noise))
        return transition

    def imagine(
        self, tensordict: TensorDictBase, noise: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One imagined step: ``(next observation, reward [*B, 1], terminated [*B, 1])``.

        The model's prediction (:meth:`transition`), then the termination and the reward of
        the transition; ``tensordict`` holds the observation and ``"action"``.
        """
        transition = self.transition(tensordict, noise)
        next_obs = transition.get(("next", self.observation_key))
        shape = (*tensordict.batch_size, 1)
        # the termination first: it may annotate the transition for the reward
        if self.termination_fn is None:
            terminated = torch.zeros(shape, dtype=torch.bool, device=next_obs.device)
        else:
            terminated = self.termination_fn(transition).to(torch.bool).reshape(shape)
        reward = self.reward_fn(transition).to(next_obs.dtype).reshape(shape)
        return next_obs, reward, terminated

    # ----------------------------------------------------------- compiling
    def compile(self, *, fullgraph: bool = False, **kwargs: object) -> ModelEnv:  # noqa: D417
        """Runs every imagined step (model, termination, reward) through :func:`torch.compile`.

        What ``ModelEnv(..., compile=True)`` calls (torchrl's ``compile=`` constructor
        option; a dict passes these keyword arguments). Unlike torchrl's
        ``EnvBase.compile``, which compiles the whole of ``step_and_maybe_reset``, this
        compiles :meth:`imagine` on plain tensors, once per batch shape (the planners keep
        theirs), at the first step; the rest of torchrl's rollout stays eager. A sample's
        noise is drawn outside the graph with ``torch.randn_like`` (the eager draws), for
        a model with ``predict``. Compiled steps equal eager ones within float32 rounding
        (``tests/test_compile.py``), not bitwise. If compilation fails, one line is logged
        and the steps run eagerly. Returns ``self``; :meth:`eager` undoes it.

        Keyword Args:
            fullgraph (bool): refuse graph breaks in the reward or termination (a break
                is then a failure, and the step runs eagerly). Defaults to ``False``.
        """
        if kwargs.pop("warmup", None) is not None or kwargs:
            unknown = sorted(kwargs) or ["warmup"]
            raise ValueError(f"compile: ModelEnv accepts only fullgraph, got {unknown}.")
        self.__dict__["_compiled_step"] = LazyCompiled(
            self._imagine_tensors, "the imagined step", fullgraph=fullgraph
        )
        return self

    def eager(self) -> ModelEnv:
        """Imagined steps run eagerly again (undoes :meth:`compile`); returns ``self``."""
        self.__dict__["_compiled_step"] = None
        return self

    @property
    def compiled(self) -> bool:
        """Whether imagined steps run through :func:`torch.compile` (:meth:`compile`)."""
        return self._compiled_step is not None

    def _imagine_tensors(
        self, observation: torch.Tensor, action: torch.Tensor, noise: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`imagine` on plain tensors (what :meth:`compile` compiles)."""
        batch = observation.shape[: observation.dim() - len(self.observation_shape)]
        tensordict = TensorDict(
            {self.observation_key: observation, self._tensor_keys.action: action},
            batch_size=batch,
        )
        return self.imagine(tensordict, noise)

    def _noise(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """The standard normal draws of a sampled step (``None`` if it does not sample)."""
        if not self.samples or not hasattr(self._group, "predict"):
            return None
        obs = tensordict.get(self.observation_key)
        return torch.randn(obs.shape, dtype=self.dtype, device=obs.device)

    # ------------------------------------------------------------ particles
    def with_particles(self, particles: int, risk_q: float = 1.0) -> ModelEnv:
        """A new environment like this one (model, functions, options, keys) but its particles.

        Args:
            particles (int): sampled trajectories per candidate, ``>= 1``.
            risk_q (float): tail fraction of the particles' returns that scores a
                candidate, in ``(0, 1]``.

        Examples:
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> env = ModelEnv(GaussianWorldModel(3, 1, hidden_sizes=(8,)), lambda t: t["action"])
            >>> pets = env.with_particles(5, risk_q=0.5)
            >>> (pets.particles, pets.risk_q, pets.model is env.model, env.particles)
            (5, 0.5, True, 1)
        """
        other = ModelEnv(
            self.model,
            self.reward_fn,
            self.termination_fn,
            sample=self.sample,
            action_bounds=self._action_bounds,
            observation_shape=self.observation_shape,
            action_shape=self.model_action_shape,
            start_states=self.start_states,
            batch_size=self.batch_size,
            particles=particles,
            risk_q=risk_q,
        )
        if self.compiled:
            other.compile(fullgraph=self._compiled_step.fullgraph)
        return other.set_keys(**asdict(self._tensor_keys))

    def rollout(
        self,
        max_steps: int,
        policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
        callback: Callable[..., object] | None = None,
        **kwargs: object,
    ) -> TensorDictBase:
        """The rollout of torchrl's :meth:`~torchrl.envs.EnvBase.rollout`, with ``P`` particles.

        With one particle this is torchrl's rollout unchanged. With ``P`` particles the
        rollout of a batch ``[*B]`` (``tensordict``, or the reset of ``auto_reset``) runs
        torchrl's rollout on ``[*B, P]`` copies of it, with one model call per step: the
        policy is called on the candidates (a ``[*B]`` TensorDict with the first particle's
        entries) and every particle plays its candidate's action, so a policy must take and
        return a TensorDict, as the planners' action setters do. Each particle's reward
        counts up to its own first ``done`` (the planners' rule), its return ``G_p`` is the
        sum of those, and the result, of batch ``[*B, T]``, holds per candidate:

        - ``("next", reward)``: ``sum_p w_p r_{p,t}``, the particles' rewards weighted by
          :func:`lower_tail_weights` of their returns, so that it sums over the steps to
          the mean of the worst ``risk_q``-fraction of the returns (``risk_q = 1``: the
          mean return);
        - ``("next", done)``, ``("next", terminated)``: once every particle has ended;
        - the action (of batch ``[*B, T]``) and, under ``particles``, every particle's own
          transitions (batch ``[*B, T, P]``).

        Keyword arguments are torchrl's (``tensordict``, ``auto_reset``,
        ``break_when_any_done``, ...), except ``actions``.
        """
        if self.particles == 1:
            return super().rollout(max_steps, policy, callback, **kwargs)
        if kwargs.get("actions") is not None:
            raise ValueError("particles > 1: pass the actions as a policy, not as actions=.")
        tensordict = kwargs.pop("tensordict", None)
        if kwargs.pop("auto_reset", True):
            tensordict = self.reset(tensordict)
        elif tensordict is None:
            raise RuntimeError("tensordict must be provided when auto_reset is False")
        batch = tensordict.batch_size
        copies = tensordict.unsqueeze(-1).expand(*batch, self.particles).clone()
        candidates = _CandidatePolicy(self, self.rand_action if policy is None else policy)
        out = super().rollout(
            max_steps, candidates, callback, auto_reset=False, tensordict=copies, **kwargs
        )
        return self._aggregate(out, batch)

    def _aggregate(self, out: TensorDictBase, batch: torch.Size) -> TensorDictBase:
        """One trajectory per candidate ``[*B, T]`` from the particles' rollout ``[*B, P, T]``."""
        keys = self._tensor_keys
        reward = out.get(("next", keys.reward))  # [*B, P, T, 1]
        done = out.get(("next", keys.done))
        # the planners' rule, per particle: rewards after its first done do not count
        count = done.to(torch.int64).cumsum(-2)
        reward = torch.where(count > done.to(torch.int64), torch.zeros_like(reward), reward)
        weights = lower_tail_weights(reward.sum(-2).squeeze(-1), self.risk_q)  # [*B, P]
        candidate_reward = (weights[..., None, None] * reward).sum(-3)  # [*B, T, 1]
        ended = (count > 0).all(-3)
        terminated = out.get(("next", keys.terminated)).to(torch.int64).cumsum(-2) > 0
        steps = out.shape[-1]
        result = TensorDict(
            {
                keys.action: out.get(keys.action)[..., 0, :, :],
                ("next", keys.reward): candidate_reward,
                ("next", keys.done): ended,
                ("next", keys.terminated): terminated.all(-3),
                keys.particles: out.transpose(-2, -1),
            },
            batch_size=(*batch, steps),
            device=out.device,
        )
        return result.refine_names(..., "time")

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The base class's step (a shallow copy, the step module, a selection), built at once.

        ``ModelBasedEnvBase._step`` copies the input, lets :attr:`world_model` write into
        the copy and selects the observation, reward and done entries; the same entries
        (the same tensors) are put into a new TensorDict here, which saves the copy and the
        selection on every imagined step.
        """
        next_obs, reward, terminated = self.world_model.step_tensors(tensordict)
        keys = self._tensor_keys
        return TensorDict(
            {
                self.observation_key: next_obs,
                keys.reward: reward,
                keys.terminated: terminated,
                keys.done: terminated.clone(),
            },
            batch_size=tensordict.batch_size,
            device=tensordict.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs_key = self.observation_key
        if tensordict is not None and obs_key in tensordict.keys(True):
            obs = tensordict.get(obs_key)
            batch = tensordict.batch_size
        elif self.start_states is not None:
            batch = self.batch_size if tensordict is None else tensordict.batch_size
            index = torch.randint(len(self.start_states), batch, device=self.start_states.device)
            obs = self.start_states.get(obs_key)[index]
        elif tensordict is not None and "_reset" in tensordict:
            # torchrl's rollout resets the imagined trajectories that ended (the planners
            # roll every candidate for the whole horizon and ignore rewards after its end):
            # with nowhere to restart from, they restart from a zero observation.
            batch = tensordict.batch_size
            obs = torch.zeros((*batch, *self.observation_shape))
        else:
            raise ValueError(
                f"ModelEnv.reset needs the start observation: pass a TensorDict holding "
                f"{obs_key!r}, or give the environment start_states."
            )
        obs = obs.to(device=self.device, dtype=self.dtype)
        flags = torch.zeros((*batch, 1), dtype=torch.bool, device=self.device)
        keys = self._tensor_keys
        return TensorDict(
            {obs_key: obs, keys.done: flags, keys.terminated: flags.clone()},
            batch_size=batch,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        """Imagined steps draw from torch's global generator: seed it with ``torch.manual_seed``."""


class _CandidatePolicy:
    """Calls a policy on the candidates and hands each candidate's action to its particles.

    torchrl's rollout calls it on the ``[*B, P]`` particles; the policy sees the ``[*B]``
    candidates (the first particle's entries) and its action is expanded over ``P``.
    """

    def __init__(self, env: ModelEnv, policy: Callable[[TensorDictBase], TensorDictBase]):
        self.env, self.policy = env, policy

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        candidates = tensordict[..., 0]
        out = self.policy(candidates)
        out = candidates if out is None else out
        key = self.env.tensor_keys.action
        action = out.get(key)
        dims = tensordict.batch_dims - 1
        shape = (*tensordict.batch_size, *action.shape[dims:])
        tensordict.set(key, action.unsqueeze(dims).expand(shape))
        return tensordict


def lower_tail_weights(returns: torch.Tensor, q: float) -> torch.Tensor:
    """Weights ``w_p`` over the last dim whose weighted sum of ``returns`` is their lower CVaR.

    With the ``P`` returns sorted from the worst, ``G_(1) <= G_(2) <= ...``, the ``j``-th
    worst gets ``clip(t - j + 1, 0, 1) / t`` with ``t = max(q P, 1)`` (the weights of
    :func:`torchrl_bv.objectives.functional.column_cvar`, on the lower tail): ``sum_p w_p
    G_p`` is the mean of the worst ``q``-fraction, the ``floor(q P)`` worst returns in full
    and a fraction of the next; ``q = 1`` gives ``1 / P`` each (the mean). A NaN return
    counts as the worst, so it reaches the score. Ties share no weight arbitrarily: the
    stable sort keeps the particles' order.

    Args:
        returns (Tensor): ``[*B, P]`` returns.
        q (float): tail fraction, in ``(0, 1]``.

    Examples:
        >>> lower_tail_weights(torch.tensor([3.0, -1.0, 0.0, 5.0]), 0.5)
        tensor([0.0000, 0.5000, 0.5000, 0.0000])
        >>> lower_tail_weights(torch.tensor([3.0, -1.0, 0.0, 5.0]), 0.3)  # t = 1.2
        tensor([0.0000, 0.8333, 0.1667, 0.0000])
        >>> lower_tail_weights(torch.tensor([3.0, -1.0]), 1.0)
        tensor([0.5000, 0.5000])
    """
    n = returns.shape[-1]
    t = max(q * n, 1.0)
    ranked = torch.where(torch.isnan(returns), torch.full_like(returns, -torch.inf), returns)
    order = ranked.argsort(dim=-1, stable=True)  # worst first
    rank = torch.arange(n, dtype=returns.dtype, device=returns.device)
    by_rank = ((t - rank).clamp(0.0, 1.0) / t).expand_as(returns)
    return torch.zeros_like(returns).scatter_(-1, order, by_rank)


class _Placeholder(TensorDictModuleBase):
    """Stands in for the step module until the environment's keys are known."""

    in_keys: list = []
    out_keys: list = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("ModelEnv is not initialised.")


def check_particles(particles: int, risk_q: float) -> None:
    """Refuses, in one line naming the argument, a particle count or tail fraction out of range.

    Examples:
        >>> check_particles(5, 0.2)
        >>> check_particles(0, 1.0)
        Traceback (most recent call last):
        ...
        ValueError: particles: expected an integer >= 1, got 0.
    """
    if not is_int(particles) or particles < 1:
        raise ValueError(f"particles: expected an integer >= 1, got {particles!r}.")
    if not is_real(risk_q) or not 0 < risk_q <= 1:
        raise ValueError(f"risk_q: expected a number in (0, 1], got {risk_q!r}.")


def _shape(
    name: str, given: tuple[int, ...] | None, group: object, dim_attr: str
) -> tuple[int, ...]:
    if given is not None:
        shape = tuple(int(s) for s in given)
        if not shape or any(s < 1 for s in shape):
            raise ValueError(f"{name} must be a non-empty tuple of positive ints, got {given!r}.")
        return shape
    dim = getattr(group, dim_attr, None)
    if not isinstance(dim, int):
        raise ValueError(
            f"{name} must be given: the world model has no {dim_attr} attribute to read it from."
        )
    n_agents = getattr(group, "n_agents", None)
    return (dim,) if n_agents is None else (int(n_agents), dim)
