"""The per-agent networks of the factored policy: n agents' MLPs in one batched module.

:class:`AgentMLP` is what every actor and per-agent critic of :mod:`sb3_hcmix.hcmix.policies` is made of: one
shared MLP (with a learned per-agent input bias standing for an agent-id one-hot) or n separate ones evaluated in one
batched matmul per layer (:class:`BatchedLinear`), so the agent dimension costs no Python loop.
"""

from __future__ import annotations

import math

import torch as th
from torch import nn


class BatchedLinear(nn.Module):
    """n independent linear layers applied in one batched matmul.

    Input and output are agent-major, ``(n, B, in) -> (n, B, out)``, so consecutive layers chain without transposes.
    Each agent's layer is initialised like :class:`torch.nn.Linear` (uniform in +-1/sqrt(in)).

    :param n: Number of independent layers (agents).
    :param in_features: Input width.
    :param out_features: Output width.
    """

    def __init__(self, n: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n, self.in_features, self.out_features = n, in_features, out_features
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(th.empty(n, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(n, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"n={self.n}, in_features={self.in_features}, out_features={self.out_features}"

    def agent_linear(self, agent: int) -> nn.Linear:
        """A standalone :class:`torch.nn.Linear` copy of one agent's layer."""
        layer = nn.Linear(self.in_features, self.out_features)
        with th.no_grad():
            layer.weight.copy_(self.weight[agent].T)
            layer.bias.copy_(self.bias[agent, 0])
        return layer


class AgentMLP(nn.Module):
    """An MLP evaluated for every agent at once: ``(B, n, in) -> (B, n, out)``.

    With ``shared=True`` one network serves all agents: the agent dimension folds into the batch, so each layer is
    one (B*n, in) GEMM. Otherwise every agent has its own weights, stored as (n, in, out) tensors and evaluated with
    batched matmuls, never a Python loop over agents.

    ``agent_id=True`` (shared weights only) gives every agent its identity as an agent-id one-hot appended to its
    input. It is implemented as what that input does to the first layer, W [x; e_i] + b = W_x x + (b + W_e[:, i]),
    i.e. a learned per-agent bias of the first layer: the same function and parameter count, without
    concatenating n extra input columns to every row.

    :param n_agents: Number of agents n.
    :param in_dim: Input width per agent (without the agent id).
    :param out_dim: Output width per agent.
    :param net_arch: Hidden layer widths.
    :param activation_fn: Activation between layers (none after the last layer).
    :param shared: Share the weights across agents.
    :param agent_id: Condition the shared network on the agent id (ignored with separate weights).
    :param layer_norm: Normalise every hidden layer's pre-activations (:class:`torch.nn.LayerNorm` over the layer's
        width, one learned gain and bias shared by the agents), as in the critics of RLPD (Ball et al. 2023).
    """

    def __init__(
        self,
        n_agents: int,
        in_dim: int,
        out_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        shared: bool = True,
        agent_id: bool = False,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.n_agents, self.in_dim, self.out_dim, self.shared = n_agents, in_dim, out_dim, shared
        self.agent_id = agent_id and shared
        widths = [in_dim, *net_arch, out_dim]
        layers: list[nn.Module] = []
        for i, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:])):
            layers.append(nn.Linear(w_in, w_out) if shared else BatchedLinear(n_agents, w_in, w_out))
            if i < len(widths) - 2:
                if layer_norm:
                    layers.append(nn.LayerNorm(w_out))
                layers.append(activation_fn())
        self.net = nn.Sequential(*layers)
        if self.agent_id:
            # initialised as nn.Linear(in_dim + n, .) would initialise the one-hot columns and the bias
            first: nn.Linear = self.net[0]  # type: ignore[assignment]
            bound = 1.0 / math.sqrt(in_dim + n_agents)
            with th.no_grad():
                first.weight.uniform_(-bound, bound)
                first.bias.uniform_(-bound, bound)
            self.agent_bias = nn.Parameter(th.empty(n_agents, first.out_features).uniform_(-bound, bound))
        else:
            self.register_parameter("agent_bias", None)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if not self.shared:
            return self.net(x.transpose(0, 1)).transpose(0, 1)
        batch = x.shape[0]
        h = x.reshape(batch * self.n_agents, self.in_dim)
        if self.agent_bias is None:
            h = self.net(h)
        else:
            layers = iter(self.net)
            h = next(layers)(h).view(batch, self.n_agents, -1) + self.agent_bias
            h = h.view(batch * self.n_agents, -1)
            for layer in layers:
                h = layer(h)
        return h.view(batch, self.n_agents, self.out_dim)

    def agent_network(self, agent: int) -> nn.Sequential:
        """A standalone copy of agent ``agent``'s network (plain Linear/activation layers, on the CPU).

        With an agent id, the agent's row of the per-agent bias is folded into the first layer's bias, so the copy
        takes the bare observation.
        """
        layers: list[nn.Module] = []
        for index, layer in enumerate(self.net):
            if isinstance(layer, BatchedLinear):
                layers.append(layer.agent_linear(agent))
            elif isinstance(layer, nn.Linear):
                copy = nn.Linear(layer.in_features, layer.out_features)
                copy.load_state_dict(layer.state_dict())
                if index == 0 and self.agent_bias is not None:
                    with th.no_grad():
                        copy.bias.add_(self.agent_bias[agent])
                layers.append(copy)
            elif isinstance(layer, nn.LayerNorm):
                norm = nn.LayerNorm(layer.normalized_shape, eps=layer.eps)
                norm.load_state_dict(layer.state_dict())
                layers.append(norm)
            else:
                layers.append(type(layer)())
        return nn.Sequential(*layers).cpu()
