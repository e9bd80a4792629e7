"""Diagonal-Gaussian world model p(s' | s, a) for one agent group (or a single agent)."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torch.distributions import Independent, Normal
from torch.nn import functional as F
from torchrl.objectives.common import AUTO_LOSS_MASK_KEYS

from torchrl_bv._checks import is_int, is_real
from torchrl_bv.modules.agent_mlp import AgentMLP
from torchrl_bv.modules.normalizer import Normalizer
from torchrl_bv.modules.stacking import check_num_learners, check_stacked, repeat_learners


class GaussianWorldModel(TensorDictModuleBase):
    """Maps (observation, action) to a diagonal Gaussian over the next observation.

    The network follows mbrl-lib's ``GaussianMLP`` as used by PETS: inputs are
    normalised with training-set statistics (:meth:`fit_normalizer`), the network
    predicts the mean and log-std of the (optionally delta, ``s' - s``) target in a
    normalised target space, and the log-std is soft-bounded to
    ``[min_log_std, max_log_std]`` with two softplus functions, so nearly deterministic
    dimensions (e.g. LunarLander's leg contacts) neither collapse to a zero variance nor
    produce NaNs. Every output (``forward``, :meth:`get_dist`, :meth:`agent_log_prob`)
    is expressed in the **raw** observation space: the inner affine maps are undone
    exactly, so log-likelihoods are comparable across models and libraries.

    Multi-agent groups (torchrl layout ``(group, "observation")`` of shape
    ``[*B, A, D]``) get one independent network per agent, evaluated in a single batched
    call (:class:`~torchrl_bv.modules.AgentMLP`); the per-agent log-likelihoods are the
    model *columns* returned by :meth:`agent_log_prob`.

    Args:
        observation_dim (int): size ``D`` of one agent's observation.
        action_dim (int): size of one agent's continuous action, or the number of
            categories when ``discrete_actions=True``.

    Keyword Args:
        group (str, optional): torchrl agent group name (e.g. ``"adversary"``); the
            default keys are then nested under it and an agent dimension is expected.
            ``None`` (default) uses the single-agent keys ``"observation"``, ...
        n_agents (int, optional): size of the agent dimension; required with ``group``.
            ``None`` means no agent dimension.
        discrete_actions (bool): actions are categorical: integer indices (``[*B]``,
            ``[*B, A]`` or with a trailing singleton) are one-hot encoded inside; one-hot
            inputs (float, integer or boolean, e.g. ``PettingZooWrapper(...,
            categorical_actions=False)``) are used as they are. Defaults to ``False``.
        hidden_sizes (sequence of int): hidden layer widths. Defaults to
            ``(100, 100, 100)``.
        activation_class (type): activation after each hidden layer. Defaults to
            :class:`torch.nn.ReLU`.
        predict_delta (bool): model ``s' - s`` instead of ``s'``. Defaults to ``True``.
        min_log_std (float): soft lower bound of the normalised log-std. Defaults to
            ``-5.0`` (mbrl-lib's ``min_logvar = -10``).
        max_log_std (float): soft upper bound of the normalised log-std. Defaults to
            ``1.0``.
        normalizer_eps (float): standard deviation below which a feature counts as
            constant and is only centred. Defaults to ``1e-6``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> model = GaussianWorldModel(8, 2, hidden_sizes=(32, 32))
        >>> td = TensorDict(
        ...     observation=torch.randn(16, 8),
        ...     action=torch.randn(16, 2),
        ...     next=TensorDict(observation=torch.randn(16, 8), batch_size=[16]),
        ...     batch_size=[16],
        ... )
        >>> model = model.fit_normalizer(td)
        >>> model(td)["next", "observation_scale"].shape
        torch.Size([16, 8])
        >>> lp = model.agent_log_prob(td)  # [*B, M] with M = 1 column
        >>> lp.shape
        torch.Size([16, 1])
        >>> dist = model.get_dist(td)
        >>> torch.allclose(dist.log_prob(td["next", "observation"]), lp.squeeze(-1))
        True

        A group of 3 agents with discrete moves, each agent with its own weights:

        >>> adv = GaussianWorldModel(16, 5, group="adversary", n_agents=3,
        ...                          discrete_actions=True, hidden_sizes=(32,))
        >>> td = TensorDict(
        ...     adversary=TensorDict(observation=torch.randn(4, 3, 16),
        ...                          action=torch.randint(5, (4, 3)), batch_size=[4, 3]),
        ...     next=TensorDict(adversary=TensorDict(observation=torch.randn(4, 3, 16),
        ...                                          batch_size=[4, 3]), batch_size=[4]),
        ...     batch_size=[4],
        ... )
        >>> adv.agent_log_prob(td).shape
        torch.Size([4, 3])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable TensorDict keys (defaults for ``group=None``).

        With ``group=g`` the defaults are ``(g, "observation")``, ``(g, "action")``,
        ``("next", g, "observation")``, ``("next", g, "observation_loc")``,
        ``("next", g, "observation_scale")`` and ``(g, "mask")``.

        Attributes:
            observation (NestedKey): current observation. Defaults to ``"observation"``.
            action (NestedKey): action taken. Defaults to ``"action"``.
            next_observation (NestedKey): recorded next observation (the target).
                Defaults to ``("next", "observation")``.
            loc (NestedKey): written mean of the next observation. Defaults to
                ``("next", "observation_loc")``.
            scale (NestedKey): written std of the next observation. Defaults to
                ``("next", "observation_scale")``.
            mask (NestedKey): optional boolean validity of each sample/agent; absent
                means all valid. Defaults to ``"mask"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        loc: NestedKey = ("next", "observation_loc")
        scale: NestedKey = ("next", "observation_scale")
        mask: NestedKey = "mask"

    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        group: str | None = None,
        n_agents: int | None = None,
        discrete_actions: bool = False,
        hidden_sizes: Sequence[int] = (100, 100, 100),
        activation_class: type[nn.Module] = nn.ReLU,
        predict_delta: bool = True,
        min_log_std: float = -5.0,
        max_log_std: float = 1.0,
        normalizer_eps: float = 1e-6,
    ) -> None:
        for name, value in (("observation_dim", observation_dim), ("action_dim", action_dim)):
            if not is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if group is not None and (not isinstance(group, str) or not group):
            raise ValueError(f"group must be None or a non-empty str, got {group!r}.")
        if group is not None and n_agents is None:
            raise ValueError(
                f"n_agents must be given with group={group!r} (torchrl groups carry an "
                "agent dimension)."
            )
        for name, value in (
            ("discrete_actions", discrete_actions),
            ("predict_delta", predict_delta),
        ):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}.")
        for name, value in (("min_log_std", min_log_std), ("max_log_std", max_log_std)):
            if not is_real(value):
                raise ValueError(f"{name} must be a float, got {value!r}.")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}.")
        if not min_log_std < max_log_std:
            raise ValueError(
                f"min_log_std must be < max_log_std, got {min_log_std!r} >= {max_log_std!r}."
            )
        super().__init__()
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.group = group
        self.n_agents = n_agents
        self.discrete_actions = discrete_actions
        self.predict_delta = predict_delta
        self.min_log_std = float(min_log_std)
        self.max_log_std = float(max_log_std)
        self.net = AgentMLP(
            observation_dim + action_dim,
            2 * observation_dim,
            n_agents=n_agents,
            hidden_sizes=hidden_sizes,
            activation_class=activation_class,
        )
        lead = () if n_agents is None else (n_agents,)
        self.input_normalizer = Normalizer(
            (*lead, observation_dim + action_dim), eps=normalizer_eps
        )
        self.target_normalizer = Normalizer((*lead, observation_dim), eps=normalizer_eps)
        self._tensor_keys = self.default_keys()
        self._set_in_out_keys()

    # ------------------------------------------------------------------ keys
    @property
    def tensor_keys(self) -> _AcceptedKeys:
        """The TensorDict keys this model reads and writes (see :meth:`set_keys`)."""
        return self._tensor_keys

    def default_keys(self) -> _AcceptedKeys:
        """The default keys for this model's ``group``."""
        g = self.group
        if g is None:
            return self._AcceptedKeys()
        return self._AcceptedKeys(
            observation=(g, "observation"),
            action=(g, "action"),
            next_observation=("next", g, "observation"),
            loc=("next", g, "observation_loc"),
            scale=("next", g, "observation_scale"),
            mask=(g, "mask"),
        )

    def set_keys(self, **kwargs: NestedKey | None) -> GaussianWorldModel:
        """Renames TensorDict keys; ``None`` restores a key's default.

        Raises:
            ValueError: for a name that is not a field of ``_AcceptedKeys``.

        Examples:
            >>> model = GaussianWorldModel(3, 1, hidden_sizes=(4,))
            >>> _ = model.set_keys(observation="obs", next_observation=("next", "obs"))
            >>> model.in_keys
            ['obs', 'action']
        """
        accepted = {f.name for f in fields(self._AcceptedKeys)}
        unknown = set(kwargs) - accepted
        if unknown:
            raise ValueError(
                f"{sorted(unknown)} are not accepted tensordict keys; accepted keys are "
                f"{sorted(accepted)}."
            )
        defaults = self.default_keys()
        for name, value in kwargs.items():
            setattr(self._tensor_keys, name, getattr(defaults, name) if value is None else value)
        self._set_in_out_keys()
        return self

    def _set_in_out_keys(self) -> None:
        keys = self._tensor_keys
        self.in_keys = [keys.observation, keys.action]
        self.out_keys = [keys.loc, keys.scale]

    # ------------------------------------------------------------- core maths
    def _encode_action(self, action: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        if self.discrete_actions and not action.is_floating_point():
            if (
                action.ndim < observation.ndim - 1
                or action.ndim > observation.ndim
                or (
                    action.ndim == observation.ndim and action.shape[-1] not in (1, self.action_dim)
                )
            ):
                raise ValueError(
                    f"discrete action ({self._tensor_keys.action!r}) must be indices (shape "
                    f"{tuple(observation.shape[:-1])} or with a trailing 1) or one-hot of width "
                    f"{self.action_dim}, got shape {tuple(action.shape)}."
                )
            if action.ndim == observation.ndim and action.shape[-1] == self.action_dim > 1:
                return action.to(observation.dtype)  # integer/boolean one-hot (torchrl OneHot)
            if action.ndim == observation.ndim:
                action = action.squeeze(-1)
            categories = torch.arange(self.action_dim, device=action.device)
            # Comparison instead of F.one_hot: one_hot is not vmappable.
            return (action.unsqueeze(-1) == categories).to(observation.dtype)
        if action.shape[-1:] != (self.action_dim,):
            kind = "one-hot width" if self.discrete_actions else "last dim"
            raise ValueError(
                f"action ({self._tensor_keys.action!r}) must have {kind} {self.action_dim}, "
                f"got shape {tuple(action.shape)}."
            )
        return action.to(observation.dtype)

    def _check_observation(self, observation: torch.Tensor) -> None:
        expected = 1 if self.n_agents is None else 2
        if (
            observation.ndim < expected
            or observation.shape[-1] != self.observation_dim
            or (self.n_agents is not None and observation.shape[-2] != self.n_agents)
        ):
            want = "[*B, D]" if self.n_agents is None else "[*B, A, D]"
            raise ValueError(
                f"observation ({self._tensor_keys.observation!r}) must have shape {want} with "
                f"D={self.observation_dim}"
                + ("" if self.n_agents is None else f", A={self.n_agents}")
                + f", got {tuple(observation.shape)}."
            )

    def _raw_head(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Network output ``[mean, raw_log_std]`` in the normalised target space."""
        self._check_observation(observation)
        x = torch.cat([observation, self._encode_action(action, observation)], -1)
        return self.net(self.input_normalizer(x))

    def _normalized_head(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and ``log_std - min_log_std`` (> 0) of the normalised target."""
        mean, raw_log_std = self._raw_head(observation, action).split(self.observation_dim, -1)
        # mbrl-lib's soft clamp, smooth with a non-zero gradient everywhere:
        #   log_std = hi - softplus(hi - raw);  log_std = lo + softplus(log_std - lo),
        # in four ops; the constant lo is added by the callers (it folds into constants).
        hi, lo = self.max_log_std, self.min_log_std
        upper = F.softplus(torch.rsub(raw_log_std, hi))
        return mean, F.softplus(torch.rsub(upper, hi - lo))

    def predict(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw-space mean and std of the next observation, from plain tensors.

        Args:
            observation (Tensor): ``[*B, D]`` (or ``[*B, A, D]`` for a group).
            action (Tensor): matching action (indices or one-hot when discrete).

        Returns:
            ``(loc, scale)``, each shaped like ``observation``.
        """
        mean, log_std_above_min = self._normalized_head(observation, action)
        norm = self.target_normalizer
        loc = norm.inverse(mean)
        if self.predict_delta:
            loc = loc + observation
        return loc, torch.exp(log_std_above_min + self.min_log_std) * norm.scale

    def log_prob(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        next_observation: torch.Tensor,
    ) -> torch.Tensor:
        """Raw-space log-likelihood of ``next_observation`` per model column ``[*B, M]``.

        The Gaussian log-density is computed directly in the normalised target space and
        corrected by the log-Jacobian of the normalisation (no distribution objects, a
        minimum of ops: this is the training hot path); it equals
        ``Normal(*predict(...)).log_prob(next_observation).sum(-1)``.
        """
        mean, log_std_above_min = self._normalized_head(observation, action)
        target = next_observation - observation if self.predict_delta else next_observation
        norm = self.target_normalizer
        lo = self.min_log_std
        # z * exp(lo), z the standardised residual; exp(-2 lo) is folded into `value`.
        z_scaled = (norm(target) - mean) * torch.exp(-log_std_above_min)
        per_dim = torch.addcmul(
            log_std_above_min, z_scaled, z_scaled, value=0.5 * math.exp(-2.0 * lo)
        )
        constant = self.observation_dim * (lo + 0.5 * math.log(2.0 * math.pi))
        # -(constant + log-Jacobian) needs no gradient: one autograd node fewer. keepdim
        # gives the single-agent column [*B, 1] directly (log_scale_sum is 0-d there).
        offset = torch.add(norm.log_scale_sum, constant).neg_()
        return torch.rsub(per_dim.sum(-1, keepdim=self.n_agents is None), offset)

    # ------------------------------------------------------ TensorDict methods
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the raw-space ``loc``/``scale`` of the next observation into ``tensordict``."""
        keys = self._tensor_keys
        loc, scale = self.predict(tensordict.get(keys.observation), tensordict.get(keys.action))
        tensordict.set(keys.loc, loc)
        tensordict.set(keys.scale, scale)
        return tensordict

    def get_dist(self, tensordict: TensorDictBase) -> Independent:
        """``Independent(Normal(loc, scale), 1)`` over the next observation, raw space.

        ``tensordict`` is only read. Its ``log_prob`` of the recorded next observation has
        shape ``[*B]`` (``[*B, A]`` for a group) and equals :meth:`agent_log_prob`.
        """
        keys = self._tensor_keys
        loc, scale = self.predict(tensordict.get(keys.observation), tensordict.get(keys.action))
        return Independent(Normal(loc, scale), 1)

    def agent_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Log-likelihood of the recorded next observation per column, ``[*B, M]``.

        ``M = 1`` without an agent dimension, ``M = n_agents`` for a group.
        """
        return self.log_prob(*self._masked_inputs(tensordict)[:3])

    def marginal_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Log-likelihood per column ``[*B, M]`` under the target normaliser's Gaussian alone.

        That Gaussian (per-feature mean and std of the training targets, fitted by
        :meth:`fit_normalizer`) is the best diagonal Gaussian that ignores the state and the
        action: a reference any trained model should beat. Raw space, like
        :meth:`agent_log_prob`.
        """
        observation, _, next_observation, _ = self._masked_inputs(tensordict)
        target = next_observation - observation if self.predict_delta else next_observation
        norm = self.target_normalizer
        z = norm(target)
        per_sample = 0.5 * z.square().sum(-1, keepdim=self.n_agents is None)
        constant = 0.5 * self.observation_dim * math.log(2.0 * math.pi)
        return -(per_sample + norm.log_scale_sum + constant)

    def _masked_inputs(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(observation, action, next_observation, mask)``, invalid entries zeroed.

        Padded slots may hold anything (NaN included); even with a zero loss weight,
        non-finite inputs would turn the parameter gradients into NaN (``0 * nan``), so
        they are replaced by zeros. Without a mask the entries are returned as stored.
        """
        keys = self._tensor_keys
        values = [
            tensordict.get(keys.observation),
            tensordict.get(keys.action),
            tensordict.get(keys.next_observation),
        ]
        mask = self.agent_mask(tensordict)
        if mask is not None:
            self._check_observation(values[0])
            valid = mask if self.n_agents is not None else mask.squeeze(-1)
            for i, value in enumerate(values):
                v = valid.reshape(*valid.shape, *(1,) * (value.ndim - valid.ndim))
                values[i] = torch.where(v, value, value.new_zeros(()))
        return (*values, mask)

    def agent_mask(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """Boolean validity ``[*B, M]`` read from the ``mask`` key, ``None`` if absent."""
        mask = tensordict.get(self._tensor_keys.mask, None)
        if mask is None:
            return None
        mask = mask.to(torch.bool)
        if self.n_agents is None:
            return mask if mask.ndim == tensordict.ndim + 1 else mask.unsqueeze(-1)
        return mask.squeeze(-1) if mask.ndim == tensordict.ndim + 2 else mask

    def submodels(self) -> list[GaussianWorldModel]:
        """``[self]``: the models whose columns :meth:`agent_log_prob` returns."""
        return [self]

    @property
    def num_columns(self) -> int:
        """Number ``M`` of columns of :meth:`agent_log_prob`."""
        return 1 if self.n_agents is None else self.n_agents

    # ------------------------------------------------------------- stacking
    @torch.no_grad()
    def stacked(self, num_learners: int) -> GaussianWorldModel:
        """``num_learners`` copies of this model as one agent-batched model.

        The copy has ``T A`` agents (``A = num_columns``, ``T = num_learners``),
        learner-major: learner ``t`` owns agents ``t A .. t A + A - 1`` (for a single agent,
        agent ``t``), each with the weights and normalisation statistics of this model's
        agent, so ``T`` learners train with one batched matrix product per layer (the
        twins of :class:`~torchrl_bv.meta.TwinMetaOptimizer`). Everything else is a deep
        copy of this model (its constructor options, keys and activations included), so a
        new option is kept by construction. Its inputs are every learner's inputs side by
        side, ``[*B, T A, D]`` (:meth:`repeat_for_learners`). A subclass that adds
        parameters or buffers must override this method (a :class:`NotImplementedError`
        names the first one it cannot stack).

        Examples:
            >>> model = GaussianWorldModel(3, 1, hidden_sizes=(8,))
            >>> twins = model.stacked(2)
            >>> twins.n_agents, twins.num_columns
            (2, 2)
            >>> obs, act, nxt = torch.randn(5, 3), torch.randn(5, 1), torch.randn(5, 3)
            >>> per_learner = twins.log_prob(
            ...     *(model.repeat_for_learners(x, 2, dim=1) for x in (obs, act, nxt)))
            >>> per_learner.shape  # [*B, T A]
            torch.Size([5, 2])
            >>> torch.allclose(per_learner[:, 1:], model.log_prob(obs, act, nxt))
            True
        """
        num_learners = check_num_learners(num_learners)
        stacked = copy.deepcopy(self)
        stacked.n_agents = num_learners * self.num_columns
        stacked.net = self.net.stacked(num_learners)
        agents = self.n_agents is not None
        for name in ("input_normalizer", "target_normalizer"):
            setattr(stacked, name, getattr(self, name).stacked(num_learners, agents=agents))
        check_stacked(
            stacked,
            (stacked.net, stacked.input_normalizer, stacked.target_normalizer),
            type(self),
        )
        return stacked

    def repeat_for_learners(self, x: torch.Tensor, num_learners: int, dim: int) -> torch.Tensor:
        """An input of this model for every learner of :meth:`stacked` (learner-major).

        Args:
            x: an observation, action or next observation of this model, ``[*B, D]`` or
                ``[*B, A, D]`` (or a per-agent statistic such as a normaliser's ``loc``).
            num_learners: ``T``, as given to :meth:`stacked`.
            dim: the number of batch dimensions ``len(B)`` (>= 0): where the agent dimension
                is, or where a single agent's learner dimension is inserted.
        """
        return repeat_learners(x, num_learners, agents=self.n_agents is not None, dim=dim)

    @torch.no_grad()
    def fit_normalizer(self, tensordict: TensorDictBase) -> GaussianWorldModel:
        """Fits the input and target normalisers on training data, returns ``self``.

        Samples whose ``mask`` entry is ``False`` are ignored (they may hold anything), and
        so are the padding steps TorchRL marks in its per-sample masks
        (``("collector", "mask")``, ``"shifted_valid"``).

        Raises:
            ValueError: if a valid entry holds NaN/inf, or a discrete action is out of range.
        """
        for key in AUTO_LOSS_MASK_KEYS:
            sample = tensordict.get(key, None)
            if sample is not None:
                valid = sample.to(torch.bool).reshape(tensordict.batch_size)
                tensordict = tensordict.exclude(key)[valid]
        keys = self._tensor_keys
        observation, action, next_observation, mask = self._masked_inputs(tensordict)
        self._check_observation(observation)
        for key, value in (
            (keys.observation, observation),
            (keys.action, action),
            (keys.next_observation, next_observation),
        ):
            if value.is_floating_point() and not torch.isfinite(value).all():
                raise ValueError(f"fit_normalizer: entry {key!r} contains NaN or inf values.")
        if (
            self.discrete_actions
            and not action.is_floating_point()
            and ((action < 0) | (action >= self.action_dim)).any()
        ):
            raise ValueError(
                f"fit_normalizer: entry {keys.action!r} must hold indices in "
                f"[0, {self.action_dim}), got values in "
                f"[{int(action.min())}, {int(action.max())}]."
            )
        if mask is not None and self.n_agents is None:
            mask = mask.squeeze(-1)
        x = torch.cat([observation, self._encode_action(action, observation)], -1)
        target = next_observation - observation if self.predict_delta else next_observation
        self.input_normalizer.fit(x, mask)
        self.target_normalizer.fit(target, mask)
        return self
