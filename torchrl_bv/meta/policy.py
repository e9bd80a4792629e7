"""Beta meta-policy over one or several bounded hyperparameters (e.g. the trade-off alpha)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from torch import nn
from torch.distributions import Beta
from torch.nn import functional as F

from torchrl_bv._checks import is_int
from torchrl_bv.meta._twins import per_agent_names
from torchrl_bv.optim import TAdam

__all__ = ["PARAMETRIZATIONS", "BetaMetaPolicy"]

# Samples are kept this far inside (0, 1) so that log_prob stays finite; a draw beyond is
# returned at this point, and log_probs scores it as the atom {u <= eps} (or {u >= 1 - eps}).
_UNIT_EPS = 1e-6
# Terms of the series of the Beta mass below _UNIT_EPS (_log_mass_below): each is about
# (a + b) * eps times the last, so 8 give float64 precision for a + b up to ~1e4.
_TAIL_TERMS = 8


def _log_mass_below(a: torch.Tensor, b: torch.Tensor, x: float) -> torch.Tensor:
    r"""``log P(u <= x)`` for ``u ~ Beta(a, b)`` and a small ``x`` (differentiable in a, b).

    The regularised incomplete Beta function by its power series (DLMF 8.17.8),
    :math:`I_x(a, b) = \frac{x^a (1-x)^b}{a B(a, b)} \sum_{n \ge 0} c_n`, ``c_0 = 1``,
    ``c_{n+1} = c_n (a + b + n) x / (a + 1 + n)``: all terms are positive, and for
    ``x = 1e-6`` a few of them reach float precision.
    """
    term = torch.ones_like(a)
    tail = torch.zeros_like(a)
    for n in range(_TAIL_TERMS):
        term = term * (a + b + n) * x / (a + 1 + n)
        tail = tail + term
    log_beta = torch.lgamma(a) + torch.lgamma(b) - torch.lgamma(a + b)
    return a * math.log(x) + b * math.log1p(-x) - torch.log(a) - log_beta + torch.log1p(tail)


def _inverse_softplus(x: torch.Tensor) -> torch.Tensor:
    return x + torch.log(-torch.expm1(-x))


PARAMETRIZATIONS = ("mean_concentration", "concentrations")


def _mlp(input_size: int, hidden_size: int, output_size: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(input_size, hidden_size), nn.ReLU(), nn.Linear(hidden_size, output_size)
    )


class BetaMetaPolicy(nn.Module):
    r"""Independent Beta distributions over bounded hyperparameters, from a stateless network.

    For every hyperparameter ``i`` with range ``[low_i, high_i]`` the policy is
    ``value_i = low_i + (high_i - low_i) * u_i`` with ``u_i ~ Beta(a_i, b_i)``. The Beta
    parameters come from a network with one hidden layer (``hidden_size`` ReLU units) whose
    input is a *learned constant* vector (the meta-policy has no state). :meth:`log_prob`
    sums the independent log-densities (in the hyperparameters' own ranges), so a REINFORCE
    update of several hyperparameters is still one scalar objective.

    **The step.** The policy is trained by an Adam-type optimiser (t-Adam in the
    reference) with one REINFORCE step per meta round (:meth:`reinforce_objective`). Once
    its statistics have settled, such an optimiser moves every parameter by about ``lr``
    per step whatever the size of the gradient, so how far the policy's mean can travel in
    a budget of steps is set by the parametrisation, not by the meta-objective's scale.
    Two details make the step follow the evidence rather than the objective's units and
    keep the bounds recoverable:

    * every ΔL is divided by the size of the run's first nonzero comparison
      (``scale_delta``): t-Adam's step is invariant to a constant gradient scale except
      through its ``eps``, whose effect is worst at the first step: a full ``~1.8 lr`` step
      in the gradient's sign for a gradient below ``sqrt(eps) = 1e-4``, ~0 for a larger
      one. Raw, one comparison at noise level (ΔL ``6e-6``) thus moved the mean by 0.1 at
      meta lr 1e-4 and by 0.48 at 1e-3, while a clear one moved it by ~0;
    * a draw is clamped to ``[1e-6, 1 - 1e-6]`` (unit position), and :meth:`log_probs`
      scores a clamped draw as the atom ``P(u <= 1e-6)`` (or ``P(u >= 1 - 1e-6)``) it
      stands for. The density at the clamp point, used before, has a score of the wrong
      sign for the draws it stands for, so a policy near a bound whose clamped draws lost
      was pushed further in and stayed there.

    **Parametrisation.** Two are offered:

    * ``"mean_concentration"`` (default): the network outputs the logit of the mean ``m``
      and the log of the total concentration above a floor,
      ``a = m s, b = (1 - m) s, s = min_total_concentration + softplus(rho)``. The mean is
      ``sigmoid`` of one output, so any mean in ``(0, 1)`` is a finite, short move away,
      and the concentration (how widely alpha is explored) is learned separately. Near a
      bound the Beta becomes J-shaped instead of needing huge concentrations. The constant
      input starts at ``input_scale`` (100): the hidden activations, and so the step of the
      mean's logit per optimiser step, scale with it. At the paper's meta lr 1e-4 with
      t-Adam, whose Student-t weight damps the first steps, this lets the mean reach 0.1 or
      0.9 from 0.5 in about 40-100 single-sample steps of a noisy synthetic objective
      (``benchmarks/bench_meta_reach.py``), where the old form moved it by about 0.03 in 200.
    * ``"concentrations"`` (the form of torchrl_bv 0.1, kept for comparison):
      ``a = min_concentration + softplus(raw_a)`` and the same for ``b``, input 1. A mean of
      0.95 then needs ``a >= 19 b``, i.e. the raw output must travel ~18 units, which an
      Adam-type step of 1e-4 per parameter does not cover in 200 steps.

    At construction the output bias is set so that the policy mean equals ``init_mean``
    exactly, with total concentration ``init_concentration`` (``a + b``), whatever the
    random hidden weights.

    Args:
        ranges: hyperparameter name -> ``(low, high)`` with ``low < high``, both finite.
            Defaults to ``{"alpha": (0.0, 1.0)}``.

    Keyword Args:
        init_mean: initial mean, in the hyperparameter's range; one float for all or a
            mapping name -> float. Defaults to the middle of each range.
        init_concentration: initial ``a + b`` of each Beta. Defaults to ``None``: ``4``
            (``Beta(2, 2)`` for a centred mean); for ``"concentrations"``
            ``4 * min_concentration``, raised to ``2 * min_concentration / u`` for a mean at
            unit position ``u`` closer than ``1/2`` to a bound.
        parametrization: ``"mean_concentration"`` (default) or ``"concentrations"``.
        min_total_concentration: floor of ``a + b`` (``"mean_concentration"``; ``>= 0``).
            The default ``2`` keeps a centred Beta unimodal and the score function bounded.
        min_concentration: lower bound of each of ``a`` and ``b`` (``"concentrations"``;
            ``>= 0``). Defaults to ``1.0``.
        hidden_size: width of the hidden layer. Defaults to ``100``.
        input_size: size of the learned constant input. Defaults to ``1``.
        input_scale: initial value of every entry of the constant input. Defaults to
            ``None``: ``100`` for ``"mean_concentration"``, ``1`` for ``"concentrations"``.
        independent: one network (hidden layer and constant input) per hyperparameter
            instead of one network with ``2 n`` outputs, so that the hyperparameters learn
            without sharing parameters or optimiser statistics (used for one alpha per
            agent). Defaults to ``False``.
        scale_delta: divide every ΔL by the size of the first nonzero comparison
            (:meth:`reinforce_objective`); ``False`` uses ΔL as it is (the step before this
            scale). Defaults to ``True``.

    Examples:
        >>> import torch
        >>> _ = torch.manual_seed(0)
        >>> policy = BetaMetaPolicy({"alpha": (0.0, 1.0)}, init_mean=0.3)
        >>> policy.mean()
        tensor([0.3000], grad_fn=<AddBackward0>)
        >>> [round(float(c), 4) for c in policy.concentrations()]  # a + b = 4
        [1.2, 2.8]
        >>> alpha = policy.sample(generator=torch.Generator().manual_seed(0))
        >>> bool(0.0 < alpha.item() < 1.0)
        True
        >>> policy.log_prob(alpha).shape  # one scalar for all hyperparameters
        torch.Size([])

        Two hyperparameters, each with its own range:

        >>> policy = BetaMetaPolicy({"alpha": (0.0, 1.0), "beta": (1e-5, 1e-3)},
        ...                         init_mean={"alpha": 0.5, "beta": 1e-4})
        >>> round(policy.as_dict(policy.mean())["beta"], 8)
        0.0001
    """

    def __init__(
        self,
        ranges: Mapping[str, Sequence[float]] | None = None,
        *,
        init_mean: float | Mapping[str, float] | None = None,
        init_concentration: float | None = None,
        parametrization: str = "mean_concentration",
        min_total_concentration: float = 2.0,
        min_concentration: float = 1.0,
        hidden_size: int = 100,
        input_size: int = 1,
        input_scale: float | None = None,
        independent: bool = False,
        scale_delta: bool = True,
    ) -> None:
        ranges = {"alpha": (0.0, 1.0)} if ranges is None else ranges
        if not isinstance(ranges, Mapping) or not ranges:
            raise ValueError(
                f"ranges must be a non-empty mapping name -> (low, high), got {ranges!r}"
            )
        if parametrization not in PARAMETRIZATIONS:
            raise ValueError(
                f"parametrization must be one of {PARAMETRIZATIONS}, got {parametrization!r}"
            )
        lows, highs = [], []
        for name, bounds in ranges.items():
            if not isinstance(name, str) or len(tuple(bounds)) != 2:
                raise ValueError(f"ranges[{name!r}] must be a pair (low, high), got {bounds!r}")
            low, high = (float(b) for b in bounds)
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ValueError(f"ranges[{name!r}] must be finite with low < high, got {bounds!r}")
            lows.append(low)
            highs.append(high)
        for field, value in (("hidden_size", hidden_size), ("input_size", input_size)):
            if not is_int(value) or value < 1:
                raise ValueError(f"{field} must be a positive int, got {value!r}")
        for field, value in (
            ("min_concentration", min_concentration),
            ("min_total_concentration", min_total_concentration),
        ):
            if isinstance(value, bool) or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{field} must be finite and >= 0, got {value!r}")
        if input_scale is None:
            input_scale = 100.0 if parametrization == "mean_concentration" else 1.0
        if not isinstance(independent, bool):
            raise ValueError(f"independent must be a bool, got {independent!r}")
        if isinstance(input_scale, bool) or not (math.isfinite(input_scale) and input_scale > 0.0):
            raise ValueError(f"input_scale must be finite and > 0, got {input_scale!r}")
        if not isinstance(scale_delta, bool):
            raise ValueError(f"scale_delta must be a bool, got {scale_delta!r}")
        floor = (
            min_total_concentration
            if parametrization == "mean_concentration"
            else 2 * min_concentration
        )
        if init_concentration is not None and not (
            math.isfinite(init_concentration) and init_concentration > floor
        ):
            name = (
                "min_total_concentration"
                if parametrization == "mean_concentration"
                else "2 * min_concentration"
            )
            raise ValueError(
                f"init_concentration must be None or finite and > {name} = {floor}, "
                f"got {init_concentration!r}"
            )
        names = list(ranges)
        if init_mean is None:
            means = [(lo + hi) / 2 for lo, hi in zip(lows, highs)]
        elif isinstance(init_mean, Mapping):
            unknown = set(init_mean) - set(names)
            if unknown:
                raise ValueError(f"init_mean names {sorted(unknown)} are not in ranges {names}")
            means = [
                float(init_mean.get(n, (lo + hi) / 2)) for n, lo, hi in zip(names, lows, highs)
            ]
        else:
            means = [float(init_mean)] * len(names)
        unit_means, totals = [], []
        for name, mean, low, high in zip(names, means, lows, highs):
            if not low < mean < high:
                raise ValueError(
                    f"init_mean for {name!r} must lie strictly inside ({low}, {high}), got {mean!r}"
                )
            unit = (mean - low) / (high - low)
            total = init_concentration
            if parametrization == "mean_concentration":
                total = max(4.0, floor + 1.0) if total is None else total
            else:
                side = min(unit, 1 - unit)
                if total is None:
                    total = max(4.0 * min_concentration, 2.0 * min_concentration / side, 1e-3)
                elif side * total <= min_concentration:
                    raise ValueError(
                        f"init_mean for {name!r} ({mean!r}) needs init_concentration > "
                        f"{min_concentration / side:.4g} so that both "
                        f"concentrations exceed min_concentration={min_concentration}"
                    )
            unit_means.append(unit)
            totals.append(total)
        super().__init__()
        self.names = names
        self.parametrization = parametrization
        self.min_concentration = float(min_concentration)
        self.min_total_concentration = float(min_total_concentration)
        self.register_buffer("low", torch.tensor(lows))
        self.register_buffer("high", torch.tensor(highs))
        self.independent = independent
        self.scale_delta = scale_delta
        n = len(names)
        # The Delta L scale per hyperparameter (reinforce_objective); 0 until it is set.
        self.register_buffer("delta_scale", torch.zeros(n))
        if independent:  # one network (and constant input) per hyperparameter
            self.constant_input = nn.Parameter(torch.full((n, input_size), float(input_scale)))
            self.net = nn.ModuleList([_mlp(input_size, hidden_size, 2) for _ in names])
        else:
            self.constant_input = nn.Parameter(torch.full((input_size,), float(input_scale)))
            self.net = _mlp(input_size, hidden_size, 2 * n)
        with torch.no_grad():
            unit = torch.tensor(unit_means, dtype=torch.float64)
            total = torch.tensor(totals, dtype=torch.float64)
            if parametrization == "mean_concentration":
                logit = torch.log(unit) - torch.log1p(-unit)
                raw_target = torch.stack([logit, _inverse_softplus(total - floor)], -1)
            else:
                target = torch.stack([unit, 1 - unit], -1) * total[:, None]
                raw_target = _inverse_softplus(target - self.min_concentration)
            nets = list(self.net) if independent else [self.net]
            inputs = list(self.constant_input) if independent else [self.constant_input]
            targets = raw_target.reshape(len(nets), -1).float()
            for net, x, target in zip(nets, inputs, targets):
                head = net[-1]
                head.bias.copy_(target - head.weight @ net[:-1](x))

    @property
    def num_hyperparameters(self) -> int:
        """Number of independent hyperparameters."""
        return len(self.names)

    def concentrations(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Concentrations ``(a, b)`` of the Betas, each of shape ``[n]``."""
        if self.independent:
            raw = torch.stack([net(x) for net, x in zip(self.net, self.constant_input)])
        else:
            raw = self.net(self.constant_input).view(-1, 2)
        if self.parametrization == "mean_concentration":
            mean = torch.sigmoid(raw[:, 0]).clamp(_UNIT_EPS, 1 - _UNIT_EPS)
            total = self.min_total_concentration + F.softplus(raw[:, 1])
            return mean * total, (1 - mean) * total
        conc = self.min_concentration + F.softplus(raw)
        return conc[:, 0], conc[:, 1]

    def distribution(self) -> Beta:
        """The Beta distributions over the unit interval (batch shape ``[n]``)."""
        return Beta(*self.concentrations())

    def _to_unit(self, value: torch.Tensor) -> torch.Tensor:
        unit = (value - self.low) / (self.high - self.low)
        return unit.clamp(_UNIT_EPS, 1 - _UNIT_EPS)

    def _from_unit(self, unit: torch.Tensor) -> torch.Tensor:
        return self.low + (self.high - self.low) * unit

    def mean(self) -> torch.Tensor:
        """Mean of every hyperparameter in its own range, shape ``[n]`` (differentiable)."""
        a, b = self.concentrations()
        return self._from_unit(a / (a + b))

    @torch.no_grad()
    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """Draws one value of every hyperparameter (shape ``[n]``, no gradient).

        Args:
            generator: random generator for reproducible draws; the global one if ``None``.
        """
        a, b = self.concentrations()
        unit = torch._sample_dirichlet(torch.stack([a, b], -1), generator=generator)[:, 0]
        return self._from_unit(unit.clamp(_UNIT_EPS, 1 - _UNIT_EPS))

    def log_probs(self, value: torch.Tensor) -> torch.Tensor:
        """Log-likelihood of every hyperparameter of ``value`` (shape ``[n]``), in its range.

        This is the log-likelihood of what :meth:`sample` returns: draws are clamped to
        ``[eps, 1 - eps]`` (``eps = 1e-6``, in unit position), so the distribution of a
        returned value is the Beta density inside and two atoms at the clamp points. Inside,
        the density of ``low + (high - low) u`` is ``Beta(u) / (high - low)``; at (or beyond)
        the lower clamp point it is the log-*mass* ``log P(u <= eps)`` of the atom, and at
        the upper one ``log P(u >= 1 - eps)``. Scoring a clamped draw by the density at
        ``eps`` instead would give a biased REINFORCE gradient (the draw lay further out,
        where the density's gradient has the other sign), which pushes a policy whose mean
        is near a bound further into it.
        """
        value = torch.as_tensor(value, dtype=self.low.dtype, device=self.low.device).detach()
        a, b = self.concentrations()
        unit = self._to_unit(value)
        inside = Beta(a, b).log_prob(unit) - torch.log(self.high - self.low)
        # the clamp points by the very arithmetic of sample()
        lower = value <= self._from_unit(torch.full_like(self.low, _UNIT_EPS))
        upper = value >= self._from_unit(torch.full_like(self.low, 1 - _UNIT_EPS))
        below = _log_mass_below(a, b, _UNIT_EPS)
        above = _log_mass_below(b, a, _UNIT_EPS)
        return torch.where(lower, below, torch.where(upper, above, inside))

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Joint log-likelihood of ``value`` (shape ``[n]``): the sum of :meth:`log_probs`."""
        return self.log_probs(value).sum(-1)

    def entropy(self) -> torch.Tensor:
        """Joint differential entropy in the hyperparameters' ranges (a scalar)."""
        return (self.distribution().entropy() + torch.log(self.high - self.low)).sum(-1)

    def as_dict(self, value: torch.Tensor) -> dict[str, float]:
        """Name -> float for a ``[n]`` vector of hyperparameter values (for logging)."""
        return dict(zip(self.names, value.detach().cpu().tolist()))

    def reinforce_objective(self, samples: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        r"""The REINFORCE objective of one meta round (to minimise), ΔL in its run's units.

        ``J = sum_i mean_k (ΔL_ki / sigma_i) log pi_i(samples_ki)``, the mean over the
        comparisons ``k`` whose ``delta`` is finite (NaN: no term). ``sigma_i``, the ΔL scale
        of hyperparameter ``i`` (buffer ``delta_scale``, saved in the state dict), is the
        root-mean-square of the first round in which its ΔL were not all 0, this round
        included, and stays fixed from then on.

        Why: t-Adam, like Adam, moves a parameter by the same amount whatever a constant
        scale of its gradients, except through ``eps`` (``1e-8``), and that is worst at the
        first step: for a gradient far above ``sqrt(eps) = 1e-4`` the Student-t weight takes
        the first gradient for an outlier and the step is ~0, below that it is a full
        ``~1.8 lr`` step in the gradient's sign. The gradient here is ΔL times the score, so
        the first step was decided by the meta-objective's units: one comparison at noise
        level (ΔL ``6e-6``, the first epoch on a small dataset) moved alpha-bar by 0.1 at
        meta lr 1e-4 and by 0.48 at 1e-3, while a clear first ΔL (``1e-2``) moved it by
        ~0. Divided by ``sigma``, the first comparison is ``+-1`` in every run and is damped
        like any first gradient, and, ``sigma`` being a constant, every later step is the
        one t-Adam takes on the raw ΔL with ``eps`` out of the way: a comparison counts by
        its size relative to the others. ``scale_delta=False`` uses ΔL as it is (the step
        before this scale).

        Args:
            samples: ``[K, n]``, the values the ``K`` sample twins trained with.
            delta: ``[K, n]`` (or ``[K, 1]``, shared by all hyperparameters), ``ΔL_k`` of
                sample twin ``k`` against the base twin for the decision hyperparameter
                ``i`` belongs to; NaN where the comparison cannot be used.

        Returns:
            The scalar objective; its gradient is the policy's REINFORCE gradient (0 when no
            comparison is usable or every ΔL so far was 0).

        Examples:
            >>> import torch
            >>> _ = torch.manual_seed(0)
            >>> policy = BetaMetaPolicy()
            >>> samples = torch.tensor([[0.7], [0.2]])
            >>> objective = policy.reinforce_objective(samples, torch.tensor([[3.0], [-4.0]]))
            >>> policy.delta_scale  # the RMS of 3 and -4, the first round's
            tensor([3.5355])
            >>> expected = (3 * policy.log_prob(samples[0]) - 4 * policy.log_prob(samples[1]))
            >>> torch.allclose(objective, expected / 12.5**0.5 / 2)
            True
            >>> _ = policy.reinforce_objective(samples[:1], torch.tensor([[1e-6]]))
            >>> policy.delta_scale  # fixed from the first round on
            tensor([3.5355])
        """
        samples = torch.as_tensor(samples, dtype=self.low.dtype, device=self.low.device)
        n = self.num_hyperparameters
        if samples.dim() != 2 or samples.shape[1] != n:
            raise ValueError(f"samples must have shape [K, {n}], got {tuple(samples.shape)}")
        k = samples.shape[0]
        delta = torch.as_tensor(delta, device=self.low.device).detach()
        if delta.dim() != 2 or delta.shape[0] != k or delta.shape[1] not in (1, n):
            raise ValueError(
                f"delta must have shape [{k}, {n}] or [{k}, 1], got {tuple(delta.shape)}"
            )
        delta = delta.expand(-1, n)
        usable = torch.isfinite(delta)
        counts = usable.sum(0)  # [n]
        if self.scale_delta:
            delta = delta / self._delta_scale(delta, usable, counts)
        log_probs = torch.stack([self.log_probs(sample) for sample in samples])  # [K, n]
        terms = delta.to(log_probs.dtype).nan_to_num() * log_probs
        return (terms.sum(0) / counts.clamp_min(1).to(terms.dtype)).sum()

    @torch.no_grad()
    def _delta_scale(
        self, delta: torch.Tensor, usable: torch.Tensor, counts: torch.Tensor
    ) -> torch.Tensor:
        """The divisor ``[n]`` of one round's ``delta [K, n]``; sets the scale if it is unset."""
        mean_sq = torch.where(usable, delta, 0).double().square().sum(0) / counts.clamp_min(1)
        unset = self.delta_scale == 0
        self.delta_scale.copy_(torch.where(unset, mean_sq.sqrt(), self.delta_scale.double()))
        # still 0: every Delta L so far was 0, this round's too, and its terms are 0
        scale = self.delta_scale.double()
        return torch.where(scale > 0, scale, torch.inf)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # A state saved before the Delta L scale existed has none: it is set afresh.
        state_dict.setdefault(prefix + "delta_scale", torch.zeros_like(self.delta_scale))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def make_optimizer(self, lr: float = 1e-4, **kwargs) -> TAdam:
        """The reference optimiser of the meta-policy: t-Adam, ``lr=1e-4`` by default."""
        return TAdam(self.parameters(), lr=lr, **kwargs)

    # ------------------------------------------------------------ defaults for a loss
    @staticmethod
    def default_ranges(
        loss_module: nn.Module, *, per_agent: bool = False
    ) -> dict[str, tuple[float, float]]:
        """The default hyperparameters of ``loss_module`` and their ranges, ``(0, 1)`` each.

        The loss's ``alpha``, or else its first declared coefficient (e.g. the CVaR level
        ``q``); with ``per_agent``, one of them per agent of the loss's world model
        (:func:`~torchrl_bv.meta.per_agent_names`). A loss that declares no coefficient
        gets ``alpha`` (the twins then refuse it).

        Args:
            loss_module: a :mod:`torchrl_bv.objectives` loss around its world model.

        Keyword Args:
            per_agent: one hyperparameter per agent of the loss's world model.

        Examples:
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> from torchrl_bv.objectives import CVaRNLLLoss, IDMOLoss
            >>> model = GaussianWorldModel(2, 1, group="adversary", n_agents=2)
            >>> BetaMetaPolicy.default_ranges(CVaRNLLLoss(model))
            {'q': (0.0, 1.0)}
            >>> BetaMetaPolicy.default_ranges(IDMOLoss(model), per_agent=True)
            {'alpha_adversary_0': (0.0, 1.0), 'alpha_adversary_1': (0.0, 1.0)}
        """
        declared = list(getattr(loss_module, "coefficients", None) or {})
        first = "alpha" if "alpha" in declared or not declared else declared[0]
        names = per_agent_names(loss_module.world_model, first) if per_agent else [first]
        return {name: (0.0, 1.0) for name in names}

    @classmethod
    def for_loss(
        cls, loss_module: nn.Module, *, per_agent: bool = False, **kwargs
    ) -> BetaMetaPolicy:
        """The default meta-policy of ``loss_module``: :meth:`default_ranges`.

        With ``per_agent`` every agent's hyperparameter gets its own network
        (``independent=True``, unless ``kwargs`` say otherwise).

        Args:
            loss_module: a :mod:`torchrl_bv.objectives` loss around its world model.

        Keyword Args:
            per_agent: one hyperparameter per agent of the loss's world model.
            **kwargs: the other options of :class:`BetaMetaPolicy` (``init_mean``, ...).

        Examples:
            >>> from torchrl_bv.modules import GaussianWorldModel
            >>> from torchrl_bv.objectives import SPMOLoss
            >>> policy = BetaMetaPolicy.for_loss(SPMOLoss(GaussianWorldModel(2, 1)))
            >>> policy.names, policy.independent
            (['alpha'], False)
        """
        kwargs.setdefault("independent", per_agent)
        return cls(cls.default_ranges(loss_module, per_agent=per_agent), **kwargs)
