"""A shift-warm-started cross-entropy planner on torchrl's :class:`MPCPlannerBase`.

torchrl's :class:`~torchrl.modules.CEMPlanner` starts every real step from a zero-mean,
unit-variance Gaussian over the action sequence and forgets the plan it refined one step
earlier. :class:`WarmCEMPlanner` keeps the final mean plan of each call and starts the
next call from it **shifted by one step** (the plan for steps ``t+1 .. t+H`` made at step
``t`` is the first guess at step ``t+1``), the last step repeated (``fill="repeat"``) or
zero (``fill="zero"``); the standard deviation is reset to ``init_std`` every step
(``reset_std=True``, the choice of iCEM) or the refined one is shifted like the mean and
kept. :meth:`~WarmCEMPlanner.reset` forgets the plan (call it at the start of an episode;
:class:`ResetPlannerOnInit` does it from torchrl's ``is_init`` flag).

``action_repeat=r`` samples one perturbation per block of ``r`` steps (held for the
block), so a candidate varies ``ceil(H / r)`` times over the horizon instead of ``H``:
smoother candidates, the same number of model calls. The mean and the elite refit stay
per step, so the one-step shift is exact.

Without a previous plan (the first call, or after :meth:`~WarmCEMPlanner.reset`) with
``init_std=1`` and ``action_repeat=1``, a call draws the same random numbers in the same
order and does the same arithmetic as torchrl's ``CEMPlanner`` (the test suite checks the
plans are bitwise equal).

Examples:
    >>> import torch
    >>> from torchrl_bv.envs import ModelEnv
    >>> from torchrl_bv.modules import GaussianWorldModel
    >>> env = ModelEnv(GaussianWorldModel(3, 1, hidden_sizes=(8,)),
    ...                lambda t: -t["next", "observation"].norm(dim=-1, keepdim=True),
    ...                action_bounds=(-1.0, 1.0))
    >>> planner = WarmCEMPlanner(env, planning_horizon=5, optim_steps=2, num_candidates=16,
    ...                          top_k=4)
    >>> start = env.reset(TensorDict(observation=torch.zeros(3), batch_size=[]))
    >>> planner.planning(start).shape, planner.plan.shape  # the plan for the next call
    (torch.Size([1]), torch.Size([1, 5, 1]))
    >>> planner.reset()
    >>> planner.plan is None
    True
"""

from __future__ import annotations

import math

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.modules.planners.cem import _PrecomputedActionsSequentialSetter
from torchrl.modules.planners.common import (
    MPCPlannerBase,
    _mask_post_done_reward,
    _planning_done_keys,
)

from torchrl_bv._checks import is_int, is_real

__all__ = ["FILLS", "ResetPlannerOnInit", "WarmCEMPlanner", "check_warm_options"]

#: How the step the shifted plan lacks is filled: the last planned step again, or zeros.
FILLS = ("repeat", "zero")


def check_warm_options(
    *, action_repeat: int = 1, fill: str = "repeat", reset_std: bool = True, init_std: float = 1.0
) -> None:
    """Refuses warm-start options :class:`WarmCEMPlanner` cannot run with (one line each).

    Raises:
        ValueError: ``"<option>: expected ..., got ..."``.

    Examples:
        >>> check_warm_options(action_repeat=2, fill="zero")
        >>> check_warm_options(fill="last")
        Traceback (most recent call last):
        ...
        ValueError: fill: expected one of repeat, zero, got 'last'.
    """
    if not is_int(action_repeat) or action_repeat < 1:
        raise ValueError(f"action_repeat: expected an integer >= 1, got {action_repeat!r}.")
    if fill not in FILLS:
        raise ValueError(f"fill: expected one of {', '.join(FILLS)}, got {fill!r}.")
    if not isinstance(reset_std, bool):
        raise ValueError(f"reset_std: expected true or false, got {reset_std!r}.")
    if not is_real(init_std) or not math.isfinite(init_std) or init_std <= 0:
        raise ValueError(f"init_std: expected a finite number > 0, got {init_std!r}.")


class WarmCEMPlanner(MPCPlannerBase):
    """CEM whose every call starts from the previous call's plan, shifted by one step.

    The planner interface is torchrl's (:class:`~torchrl.modules.planners.MPCPlannerBase`:
    ``planning(td) -> first action``, ``forward`` writes it), so
    :class:`~torchrl_bv.envs.MPCPolicy` and :func:`~torchrl_bv.envs.make_planner`
    (``name="cem_warm"``) take it like ``CEMPlanner``. Each iteration samples
    ``num_candidates`` action sequences ``mean + std * eps`` (clipped to the action spec),
    rolls them out in ``env`` (one batched call per imagined step), ranks them by their
    return up to their first ``done`` and refits ``mean`` and ``std`` to the ``top_k`` best;
    the first action of the final mean is returned.

    State: :attr:`plan` (``[*B, 1, H, A]``: the mean the next call starts from, already
    shifted) and :attr:`plan_std`, ``None`` until the first call and after
    :meth:`reset`. A call whose batch shape differs from the stored plan's starts cold.

    Args:
        env (EnvBase): the environment the candidates are rolled out in (a
            :class:`~torchrl_bv.envs.ModelEnv` or any batch-unlocked torchrl env).
        planning_horizon (int): imagined steps per candidate ``H``.
        optim_steps (int): CEM iterations per call; ``0`` returns the first action of the
            warm start itself (the shifted previous plan).
        num_candidates (int): sampled action sequences per iteration.
        top_k (int): elites that refit the Gaussian, at most ``num_candidates``.

    Keyword Args:
        reward_key (NestedKey): the imagined reward. Defaults to ``("next", "reward")``.
        action_key (NestedKey): where the action is written. Defaults to ``"action"``.
        action_repeat (int): steps each sampled perturbation is held for. Defaults to 1.
        fill (str): the new last step of a shifted plan: ``"repeat"`` (the old last step,
            default) or ``"zero"``.
        reset_std (bool): start every call from ``init_std`` (default) instead of the
            shifted refined std (whose new last step is ``init_std``).
        init_std (float): the std of a cold start and of ``reset_std``. Defaults to 1.

    Examples:
        >>> import torch
        >>> from torchrl_bv.envs import ModelEnv
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> env = ModelEnv(GaussianWorldModel(2, 1, hidden_sizes=(4,)),
        ...                lambda t: -t["next", "observation"].abs().sum(-1, keepdim=True),
        ...                action_bounds=(-1.0, 1.0))
        >>> planner = WarmCEMPlanner(env, 4, 2, 8, 2)
        >>> td = env.reset(TensorDict(observation=torch.ones(2), batch_size=[]))
        >>> first = planner.planning(td)
        >>> shifted = planner.plan.clone()
        >>> planner.optim_steps = 0  # no refinement: the warm start itself
        >>> torch.equal(planner.planning(td), shifted[0, 0])
        True
    """

    def __init__(
        self,
        env: EnvBase,
        planning_horizon: int,
        optim_steps: int,
        num_candidates: int,
        top_k: int,
        *,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
        action_repeat: int = 1,
        fill: str = "repeat",
        reset_std: bool = True,
        init_std: float = 1.0,
    ) -> None:
        for name, value, low in (
            ("planning_horizon", planning_horizon, 1),
            ("optim_steps", optim_steps, 0),
            ("num_candidates", num_candidates, 1),
            ("top_k", top_k, 1),
        ):
            if not is_int(value) or value < low:
                raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}.")
        if top_k > num_candidates:
            raise ValueError(
                f"top_k: expected at most num_candidates ({num_candidates}), got {top_k}."
            )
        check_warm_options(
            action_repeat=action_repeat, fill=fill, reset_std=reset_std, init_std=init_std
        )
        super().__init__(env=env, action_key=action_key)
        self.planning_horizon = planning_horizon
        self.optim_steps = optim_steps
        self.num_candidates = num_candidates
        self.top_k = top_k
        self.reward_key = reward_key
        self.action_repeat = action_repeat
        self.fill = fill
        self.reset_std = reset_std
        self.init_std = float(init_std)
        self.plan: torch.Tensor | None = None
        self.plan_std: torch.Tensor | None = None

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forgets the warm plan (all of it, or the batch entries where ``mask`` is true).

        Call it when an episode starts, so that its first step does not start from the
        end of the previous episode's plan.
        """
        if mask is None or self.plan is None:
            self.plan = self.plan_std = None
            return
        mask = mask.reshape(self.plan.shape[:-3]).to(self.plan.device)
        self.plan[mask] = 0.0
        assert self.plan_std is not None
        self.plan_std[mask] = self.init_std

    def _start(
        self, stats_shape: tuple[int, ...], device: torch.device | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The mean and std the iterations start from: the warm plan, or a cold start."""
        dtype = self.env.action_spec.dtype
        if self.plan is None or self.plan.shape != torch.Size(stats_shape):
            mean = torch.zeros(*stats_shape, device=device, dtype=dtype)
            return mean, torch.full_like(mean, self.init_std)
        mean = self.plan.clone()
        std = torch.full_like(mean, self.init_std) if self.reset_std else self.plan_std.clone()
        return mean, std

    @staticmethod
    def _shifted(x: torch.Tensor, fill: float | None) -> torch.Tensor:
        """``x [*B, 1, H, A]`` one step on: ``x[..., 1:, :]``, then a step of ``fill``.

        ``fill=None`` repeats the last step.
        """
        last = x[..., -1:, :] if fill is None else torch.full_like(x[..., -1:, :], fill)
        return torch.cat([x[..., 1:, :], last], dim=-2)

    def _noise(self, shape: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
        """Standard normal perturbations ``[*B, K, H, A]``, one per block of ``action_repeat``."""
        if self.action_repeat == 1:
            return torch.randn(*shape, device=like.device, dtype=like.dtype)
        horizon = shape[-2]
        blocks = -(-horizon // self.action_repeat)
        eps = torch.randn(*shape[:-2], blocks, shape[-1], device=like.device, dtype=like.dtype)
        return eps.repeat_interleave(self.action_repeat, dim=-2)[..., :horizon, :]

    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Plans from ``tensordict``'s state; returns the first action ``[*B, A]``."""
        batch_size = tensordict.batch_size
        spec_shape = self.action_spec.shape
        action_shape = (*batch_size, self.num_candidates, self.planning_horizon, *spec_shape)
        stats_shape = (*batch_size, 1, self.planning_horizon, *spec_shape)
        topk_shape = (*batch_size, self.top_k, self.planning_horizon, *spec_shape)
        time_dim = len(spec_shape) - 3
        k_dim = len(spec_shape) - 4
        start = tensordict.unsqueeze(-1).expand(*batch_size, self.num_candidates).to_tensordict()
        means, stds = self._start(stats_shape, tensordict.device)
        container = TensorDict(
            {
                "tensordict": start,
                "stats": TensorDict(
                    {"_action_means": means, "_action_stds": stds},
                    [*batch_size, 1, self.planning_horizon],
                ),
            },
            batch_size,
        )
        for _ in range(self.optim_steps):
            actions_means = container.get(("stats", "_action_means"))
            actions_stds = container.get(("stats", "_action_stds"))
            actions = actions_means + actions_stds * self._noise(action_shape, actions_means)
            actions = self.env.action_spec.project(actions)
            rollout = self.env.rollout(
                max_steps=self.planning_horizon,
                policy=_PrecomputedActionsSequentialSetter(actions),
                auto_reset=False,
                tensordict=container.get("tensordict").clone(),
                break_when_any_done=False,
            )
            returns = _mask_post_done_reward(
                rollout,
                reward_key=self.reward_key,
                done_key=_planning_done_keys(self.env),
                time_dim=time_dim,
            ).sum(dim=time_dim, keepdim=True)
            _, top_k = returns.topk(self.top_k, dim=k_dim)
            best = actions.gather(k_dim, top_k.expand(topk_shape))
            container.set_(("stats", "_action_means"), best.mean(dim=k_dim, keepdim=True))
            container.set_(("stats", "_action_stds"), best.std(dim=k_dim, keepdim=True))
        means = container.get(("stats", "_action_means"))
        stds = container.get(("stats", "_action_stds"))
        self.plan = self._shifted(means, None if self.fill == "repeat" else 0.0)
        self.plan_std = self._shifted(stds, self.init_std)
        return means[..., 0, 0, :]


class ResetPlannerOnInit(TensorDictModuleBase):
    """Resets a :class:`WarmCEMPlanner` where an episode starts (torchrl's ``is_init``).

    Put it before the planning policy in a :class:`~tensordict.nn.TensorDictSequential`
    run on an environment with an :class:`~torchrl.envs.InitTracker` transform: at the
    first step of every episode (``is_init`` true) the planner's warm plan of that batch
    entry is forgotten, so a collector that resets the environment after an episode does
    not carry the old plan into the new one. A tensordict without the flag passes through.

    Examples:
        >>> import torch
        >>> from torchrl_bv.envs import ModelEnv
        >>> from torchrl_bv.modules import GaussianWorldModel
        >>> env = ModelEnv(GaussianWorldModel(2, 1, hidden_sizes=(4,)),
        ...                lambda t: -t["next", "observation"].abs().sum(-1, keepdim=True))
        >>> planner = WarmCEMPlanner(env, 3, 1, 4, 2)
        >>> _ = planner.planning(env.reset(TensorDict(observation=torch.ones(2), batch_size=[])))
        >>> _ = ResetPlannerOnInit(planner)(TensorDict(is_init=torch.tensor([True]), batch_size=[]))
        >>> planner.plan is None
        True
    """

    def __init__(self, planner: WarmCEMPlanner, init_key: NestedKey = "is_init") -> None:
        super().__init__()
        self.planner = [planner]  # not a submodule: the policy owns the planner
        self.init_key = init_key
        self.in_keys = [init_key]
        self.out_keys: list[NestedKey] = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Resets the planner where ``tensordict[init_key]`` is true."""
        flag = tensordict.get(self.init_key, None)
        if flag is None:
            return tensordict
        planner = self.planner[0]
        flag = flag.reshape(*tensordict.batch_size, -1).any(-1)
        if bool(flag.all()):
            planner.reset()
        elif bool(flag.any()):
            planner.reset(flag)
        return tensordict
