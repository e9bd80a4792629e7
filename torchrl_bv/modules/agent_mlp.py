"""An MLP with one independent set of weights per agent, evaluated in one batched call."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_bv._checks import is_int
from torchrl_bv.modules.stacking import check_num_learners, repeat_learners


class AgentMLP(nn.Module):
    """Multi-layer perceptron whose agents each own their weights, computed without a loop.

    With ``n_agents=None`` it is an ordinary MLP on inputs ``[*B, in_features]`` (weights
    ``[in, out]``, one :func:`torch.addmm` per layer, as fast as :class:`torch.nn.Linear`).
    With ``n_agents=A`` the inputs are ``[*B, A, in_features]`` and layer ``k`` holds a
    weight ``[A, in, out]``: all agents are evaluated by one :func:`torch.baddbmm` per
    layer, so agent ``a``'s output depends only on agent ``a``'s input and parameters.

    Every weight is a plain :class:`~torch.nn.Parameter`, so the network works with
    :meth:`tensordict.TensorDict.from_module` / ``to_module`` and under an outer
    :func:`torch.vmap` over stacked parameter sets (unlike a module that calls ``vmap``
    itself over its agents).

    Args:
        in_features (int): input width per agent.
        out_features (int): output width per agent.

    Keyword Args:
        n_agents (int, optional): number of agents; ``None`` for no agent dimension.
        hidden_sizes (sequence of int): widths of the hidden layers. Defaults to
            ``(100, 100, 100)``.
        activation_class (type): activation module class placed after each hidden
            layer. Defaults to :class:`torch.nn.ReLU`.

    Examples:
        >>> import torch
        >>> net = AgentMLP(3, 2, n_agents=4, hidden_sizes=(8,))
        >>> net(torch.randn(5, 4, 3)).shape
        torch.Size([5, 4, 2])
        >>> net.weights[0].shape  # [agents, in, out]
        torch.Size([4, 3, 8])
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        n_agents: int | None = None,
        hidden_sizes: Sequence[int] = (100, 100, 100),
        activation_class: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        for name, value in (("in_features", in_features), ("out_features", out_features)):
            if not is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if n_agents is not None and (not is_int(n_agents) or n_agents < 1):
            raise ValueError(f"n_agents must be None or a positive int, got {n_agents!r}.")
        hidden_sizes = tuple(hidden_sizes)
        if any(not is_int(h) or h < 1 for h in hidden_sizes):
            raise ValueError(
                f"hidden_sizes must be a sequence of positive ints, got {hidden_sizes!r}."
            )
        if not (isinstance(activation_class, type) and issubclass(activation_class, nn.Module)):
            raise ValueError(
                f"activation_class must be a torch.nn.Module subclass, got {activation_class!r}."
            )
        self.in_features = in_features
        self.out_features = out_features
        self.n_agents = n_agents
        self.hidden_sizes = hidden_sizes
        sizes = (in_features, *hidden_sizes, out_features)
        lead = () if n_agents is None else (n_agents,)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bias_shape = (*lead, 1, fan_out) if n_agents is not None else (fan_out,)
            self.weights.append(nn.Parameter(torch.empty(*lead, fan_in, fan_out)))
            self.biases.append(nn.Parameter(torch.empty(bias_shape)))
        self.activations = nn.ModuleList(activation_class() for _ in hidden_sizes)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """The initialisation of :class:`torch.nn.Linear`, drawn independently per agent."""
        for weight, bias in zip(self.weights, self.biases):
            bound = 1.0 / math.sqrt(weight.shape[-2])
            weight.uniform_(-bound, bound)
            bias.uniform_(-bound, bound)

    @torch.no_grad()
    def stacked(self, num_learners: int) -> AgentMLP:
        """``num_learners`` copies of this network as one network of ``T A`` agents.

        Learner-major (``torchrl_bv.modules.stacking``): agent ``t A + a`` of the copy holds
        agent ``a``'s weights (``A = 1`` without an agent dimension). The activations and
        every other attribute are deep copies; the weights are new parameters.

        Examples:
            >>> net = AgentMLP(3, 2, hidden_sizes=(8,))
            >>> twins = net.stacked(2)
            >>> twins.n_agents, tuple(twins.weights[0].shape), tuple(twins.biases[0].shape)
            (2, (2, 3, 8), (2, 1, 8))
            >>> x = torch.randn(5, 3)
            >>> torch.allclose(twins(torch.stack([x, x], 1))[:, 1], net(x))
            True
        """
        num_learners = check_num_learners(num_learners)
        agents = self.n_agents is not None
        stacked = copy.deepcopy(self)
        stacked.n_agents = num_learners * (self.n_agents if agents else 1)

        def repeat(t: torch.Tensor) -> nn.Parameter:
            value = repeat_learners(t.detach(), num_learners, agents=agents)
            return nn.Parameter(value.clone(memory_format=torch.contiguous_format))

        stacked.weights = nn.ParameterList(repeat(w) for w in self.weights)
        # a single network's bias [out] becomes the agents' [T, 1, out]
        stacked.biases = nn.ParameterList(
            repeat(b if agents else b.unsqueeze(0)) for b in self.biases
        )
        return stacked

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Evaluates the network on ``x`` of shape ``[*B, in]`` (or ``[*B, A, in]``)."""
        if self.n_agents is None:
            return self._forward_single(x)
        return self._forward_agents(x)

    def _layers(self) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], list[nn.Module]]:
        # Read the containers' dicts directly: indexing a ParameterList/ModuleList goes
        # through nn.Module.__getattr__ and string conversions per layer, a measurable cost
        # at small batch sizes. Entries swapped in by TensorDict.to_module (e.g. under
        # torch.vmap) live in these dicts too.
        weights = self.weights._parameters.values()
        biases = self.biases._parameters.values()
        return list(zip(weights, biases)), list(self.activations._modules.values())

    def _forward_single(self, x: torch.Tensor) -> torch.Tensor:
        h = x if x.ndim == 2 else x.reshape(-1, self.in_features)
        layers, activations = self._layers()
        for (weight, bias), activation in zip(layers, activations):
            h = activation(torch.addmm(bias, h, weight))
        weight, bias = layers[-1]
        h = torch.addmm(bias, h, weight)
        return h if x.ndim == 2 else h.reshape(*x.shape[:-1], self.out_features)

    def _forward_agents(self, x: torch.Tensor) -> torch.Tensor:
        batch_shape = x.shape[:-2]
        # [A, N, in]: the agent dim leads so that baddbmm pairs agent a with weight a.
        h = x.reshape(-1, self.n_agents, self.in_features).transpose(0, 1)
        layers, activations = self._layers()
        for (weight, bias), activation in zip(layers, activations):
            h = activation(torch.baddbmm(bias, h, weight))
        weight, bias = layers[-1]
        h = torch.baddbmm(bias, h, weight)
        return h.transpose(0, 1).reshape(*batch_shape, self.n_agents, self.out_features)
