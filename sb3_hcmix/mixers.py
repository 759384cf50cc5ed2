"""Monotonic value mixers: Q_tot = f(Q_1, ..., Q_n; s, o_1..o_n) with dQ_tot/dQ_i >= 0.

Every mixer subclasses :class:`Mixer`, is built as ``cls(n_agents=..., state_dim=..., agent_obs_dim=...,
**mixer_kwargs)`` and has the same interface::

    forward(agent_qs: (B, n), state: (B, state_dim), agent_obs: (B, n, obs_dim)) -> (B, 1)

so the critic can swap them freely: :class:`Mixer` checks the shapes and calls the subclass's :meth:`Mixer.mix`;
mixers that do not need ``state`` or ``agent_obs`` ignore them. The built-in ones, by name (:data:`MIXERS`):

- ``"vdn"``, :class:`VDNMixer`: the sum (Sunehag et al. 2018).
- ``"qmix"``, :class:`QMixer`: the PyMARL/EPyMARL QMIX hypernetwork mixer (Rashid et al. 2018).
- ``"hgcn"``, :class:`HGCNMixer`: two hypergraph convolutions (paper eqs. 14-17) followed by QMIX on the global
  state (HCMIX).

Your own mixer: subclass :class:`Mixer`, implement :meth:`Mixer.mix` (keep it monotone in every Q_i), and pass
``mixer_class=YourMixer, mixer_kwargs={...}`` to :class:`sb3_hcmix.HCMIXDDPG` (or in its ``policy_kwargs``).
"""

from __future__ import annotations

from typing import Any

import torch as th
from torch import nn
from torch.nn import functional as F

#: Names accepted by :func:`make_mixer` (and by the ``mixer`` argument of the algorithms), see :data:`MIXERS`.
MIXER_NAMES: tuple[str, ...] = ("hgcn", "qmix", "vdn")


def _check_positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


class Mixer(nn.Module):
    """Base class of the mixers: Q_tot = f(Q_1, ..., Q_n; s, o), monotone in every Q_i.

    Subclasses implement :meth:`mix` and may override :meth:`frozen_mix` (a cheaper path for the actor loss);
    :meth:`forward` and :meth:`frozen_forward` check the input shapes first. The critic builds a mixer as
    ``cls(n_agents=n, state_dim=..., agent_obs_dim=..., **mixer_kwargs)``.

    :param n_agents: Number of agents n.
    :param state_dim: Length of the global state s (``None``: the mixer does not read it).
    :param agent_obs_dim: Length of one agent's observation o_i (``None``: the mixer does not read it).
    """

    def __init__(self, n_agents: int, state_dim: int | None = None, agent_obs_dim: int | None = None) -> None:
        super().__init__()
        _check_positive_int("n_agents", n_agents)
        for name, value in (("state_dim", state_dim), ("agent_obs_dim", agent_obs_dim)):
            if value is not None:
                _check_positive_int(name, value)
        self.n_agents = n_agents
        self.state_dim = state_dim
        self.agent_obs_dim = agent_obs_dim

    def _check(self, agent_qs: th.Tensor, state: th.Tensor | None, agent_obs: th.Tensor | None) -> None:
        if agent_qs.dim() != 2 or agent_qs.shape[1] != self.n_agents:
            raise ValueError(f"agent_qs must have shape (B, {self.n_agents}), got {tuple(agent_qs.shape)}")
        batch = agent_qs.shape[0]
        if self.state_dim is not None and (state is None or tuple(state.shape) != (batch, self.state_dim)):
            got = None if state is None else tuple(state.shape)
            raise ValueError(f"state must have shape ({batch}, {self.state_dim}), got {got}")
        if self.agent_obs_dim is not None and (
            agent_obs is None or tuple(agent_obs.shape) != (batch, self.n_agents, self.agent_obs_dim)
        ):
            got = None if agent_obs is None else tuple(agent_obs.shape)
            raise ValueError(f"agent_obs must have shape ({batch}, {self.n_agents}, {self.agent_obs_dim}), got {got}")

    def mix(self, agent_qs: th.Tensor, state: th.Tensor | None, agent_obs: th.Tensor | None) -> th.Tensor:
        """(B, n) agent values, (B, state_dim) states, (B, n, obs_dim) observations -> (B, 1) Q_tot."""
        raise NotImplementedError(f"{type(self).__name__} must implement mix(agent_qs, state, agent_obs)")

    def frozen_mix(self, agent_qs: th.Tensor, state: th.Tensor | None, agent_obs: th.Tensor | None) -> th.Tensor:
        """Same value as :meth:`mix`, which only needs to be differentiable in ``agent_qs`` (the actor loss needs
        dQ_tot/dQ_i and no mixer gradient, so the mixer's parameters may act as constants). Default: :meth:`mix`."""
        return self.mix(agent_qs, state, agent_obs)

    def forward(
        self, agent_qs: th.Tensor, state: th.Tensor | None = None, agent_obs: th.Tensor | None = None
    ) -> th.Tensor:
        """:return: (B, 1) Q_tot (:meth:`mix`), after checking the shapes."""
        self._check(agent_qs, state, agent_obs)
        return self.mix(agent_qs, state, agent_obs)

    def frozen_forward(
        self, agent_qs: th.Tensor, state: th.Tensor | None = None, agent_obs: th.Tensor | None = None
    ) -> th.Tensor:
        """:return: (B, 1) Q_tot (:meth:`frozen_mix`, what the actor loss calls), after checking the shapes."""
        self._check(agent_qs, state, agent_obs)
        return self.frozen_mix(agent_qs, state, agent_obs)


def check_mixer_class(cls: Any, parameter: str = "mixer_class") -> type[Mixer]:
    """Validate a mixer class.

    :param cls: The class to check.
    :param parameter: The parameter name to quote in the error message.
    :return: ``cls`` unchanged.
    :raises TypeError: If ``cls`` is not a subclass of :class:`Mixer`.
    """
    if not (isinstance(cls, type) and issubclass(cls, Mixer)):
        raise TypeError(f"{parameter} must be a subclass of sb3_hcmix.mixers.Mixer, got {cls!r}")
    return cls


#: Non-negative activations of the HGCN incidence H = act(Linear(o_i)): ReLU (paper eq. 15) or softplus.
INCIDENCE_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "softplus": nn.Softplus}
#: The default incidence activation (docs/ALGORITHMS.md: a ReLU incidence row that reaches 0 never recovers).
HGCN_DEFAULT_INCIDENCE = "softplus"


def check_mixer_name(name: str, parameter: str = "mixer") -> str:
    """Validate a mixer name.

    :param name: The name to check.
    :param parameter: The parameter name to quote in the error message.
    :return: ``name`` unchanged.
    :raises ValueError: If ``name`` is not one of :data:`MIXER_NAMES`.
    """
    if not isinstance(name, str) or name not in MIXER_NAMES:
        raise ValueError(f"{parameter} must be one of {list(MIXER_NAMES)}, got {name!r}")
    return name


class VDNMixer(Mixer):
    """Value decomposition network: Q_tot = sum_i Q_i (no parameters; reads neither the state nor the observations).

    :param n_agents: Number of agents (only checked against the input).
    :param state_dim: Ignored (the common constructor signature).
    :param agent_obs_dim: Ignored (the common constructor signature).
    """

    def __init__(self, n_agents: int, state_dim: int | None = None, agent_obs_dim: int | None = None) -> None:
        super().__init__(n_agents)

    def mix(self, agent_qs: th.Tensor, state: th.Tensor | None = None, agent_obs: th.Tensor | None = None) -> th.Tensor:
        """:return: (B, 1) sum of the (B, n) agent values."""
        return agent_qs.sum(dim=-1, keepdim=True)


class QMixer(Mixer):
    """QMIX mixing network conditioned on the global state (EPyMARL layout, two-layer hypernetworks).

    Q_tot = w_final(s)^T ELU(W_1(s)^T Q + b_1(s)) + V(s), with abs() on W_1 and w_final so Q_tot is monotone in Q.

    The first layers of the four state networks (w_1, w_final, b_1, V) all read the same state; they are stored as one
    fused linear layer, which is the same parametrisation (same fan-in, so the same default initialisation) but one
    matmul instead of four on the hot path.

    :param n_agents: Number of agents n.
    :param state_dim: Length of the global state s.
    :param embed_dim: Width of the mixing layer (QMIX: 32).
    :param hypernet_embed: Hidden width of the two-layer hypernetworks for the weights (QMIX: 64).
    :param agent_obs_dim: Ignored (the common constructor signature; QMIX reads only the state).
    """

    def __init__(
        self,
        n_agents: int,
        state_dim: int,
        embed_dim: int = 32,
        hypernet_embed: int = 64,
        agent_obs_dim: int | None = None,
    ) -> None:
        _check_positive_int("state_dim", state_dim)  # required here, optional in the base class
        super().__init__(n_agents, state_dim)
        _check_positive_int("embed_dim", embed_dim)
        _check_positive_int("hypernet_embed", hypernet_embed)
        self.embed_dim = embed_dim
        self.hypernet_embed = hypernet_embed
        # [hidden of w_1 | hidden of w_final | b_1 | hidden of V]
        self._splits = (hypernet_embed, hypernet_embed, embed_dim, embed_dim)
        self.hyper_in = nn.Linear(state_dim, sum(self._splits))
        self.hyper_w_1 = nn.Linear(hypernet_embed, embed_dim * n_agents)
        self.hyper_w_final = nn.Linear(hypernet_embed, embed_dim)
        self.v_out = nn.Linear(embed_dim, 1)

    def hyper_weights(self, state: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The state-conditioned mixing weights: |W_1| (B, n, embed), b_1 (B, embed), |w_final| (B, embed), V (B, 1)."""
        h_w1, h_wf, b_1, h_v = self.hyper_in(state).split(self._splits, dim=-1)
        w_1 = self.hyper_w_1(F.relu(h_w1)).abs().view(state.shape[0], self.n_agents, self.embed_dim)
        w_final = self.hyper_w_final(F.relu(h_wf)).abs()
        v = self.v_out(F.relu(h_v))
        return w_1, b_1, w_final, v

    @staticmethod
    def mix_with_weights(agent_qs: th.Tensor, weights: tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]) -> th.Tensor:
        """(B, n) agent values and :meth:`hyper_weights` -> (B, 1) Q_tot."""
        w_1, b_1, w_final, v = weights
        # per-sample (1 x n) @ (n x embed) as multiply-and-sum: bmm on these tiny matrices is slower on CPU
        hidden = F.elu((agent_qs.unsqueeze(-1) * w_1).sum(dim=1) + b_1)  # (B, embed)
        return (hidden * w_final).sum(dim=-1, keepdim=True) + v

    def mix(self, agent_qs: th.Tensor, state: th.Tensor, agent_obs: th.Tensor | None = None) -> th.Tensor:
        """:return: (B, 1) Q_tot for (B, n) agent values and (B, state_dim) states."""
        return self.mix_with_weights(agent_qs, self.hyper_weights(state))

    def frozen_mix(self, agent_qs: th.Tensor, state: th.Tensor, agent_obs: th.Tensor | None = None) -> th.Tensor:
        """Same value as :meth:`mix`, differentiable in ``agent_qs`` only (the mixer's parameters as constants).

        The actor loss needs dQ_tot/dQ_i but no mixer gradient; computing the state-dependent weights without
        autograd skips recording (and walking) the hypernetwork graph.
        """
        with th.no_grad():
            weights = self.hyper_weights(state)
        return self.mix_with_weights(agent_qs, weights)


def _safe_pow(x: th.Tensor, exponent: float) -> th.Tensor:
    """x**exponent (exponent < 0) with 0 where x == 0 (empty hyperedges / isolated vertices), never inf or NaN.

    inf**exponent is 0 for a negative exponent, so masking the zeros to inf before the power does it in two ops.
    Only ever called on detached degrees, so no gradient flows through the masked branch.
    """
    return th.where(x > 0, x, th.inf).pow(exponent)


class HGCNMixer(Mixer):
    """HCMIX mixer: two hypergraph convolutions of the agent values (paper eqs. 14-17), then QMIX on the state.

    - Incidence (eq. 15): H_1 = softplus(Linear(o_i)) for each agent's own observation, H of shape (n, n_edges),
      H > 0 (``incidence="relu"``: the printed ReLU, whose rows die in training, see ``incidence``).
    - Optional self-loops (eq. 16's block-diagonal H_a term, as the authors' HGCN-MIX code implements it): n extra
      hyperedges mean(H_1) * I appended to H, with the mean one detached scalar over the batch.
    - One layer: x' = D^-1/2 H W B^-1 H^T D^-1/2 x with W = diag(|w|) (w learnable, initialised to ones),
      B = diag(column sums of H), D = diag(row sums of H |W|). B and D come from a detached H and |w|, as in the
      reference code, and inverse degrees of empty hyperedges / all-zero rows are 0 instead of inf.
    - Two layers with their own w and the same H, no nonlinearity between them (eq. 17); node features are the scalar
      Q_i, so eq. 14's projection P is absorbed into |w| (a non-negative scalar per layer would be redundant).
    - The refined Q' then goes through :class:`QMixer` on the global state.

    Every factor is non-negative (softplus or ReLU H, |w|, abs in QMIX), so Q_tot is monotone in every Q_i.

    :param n_agents: Number of agents n.
    :param state_dim: Length of the global state s.
    :param agent_obs_dim: Length of one agent's observation o_i.
    :param n_edges: Number of learned hyperedges (the reference uses 32).
    :param self_loops: Append the n self-loop hyperedges of eq. 16.
    :param embed_dim: Width of the QMIX mixing layer.
    :param hypernet_embed: Hidden width of the QMIX hypernetworks.
    :param incidence: Activation of the incidence, ``"softplus"`` (default) or ``"relu"`` (eq. 15 as printed). A ReLU
        incidence row that reaches 0 cuts its agent out of both convolutions for good (its Q_i, and so its actor, get
        no gradient again); in training every row did (docs/ALGORITHMS.md). Softplus keeps H > 0.
    """

    def __init__(
        self,
        n_agents: int,
        state_dim: int,
        agent_obs_dim: int,
        n_edges: int = 32,
        self_loops: bool = False,
        embed_dim: int = 32,
        hypernet_embed: int = 64,
        incidence: str = HGCN_DEFAULT_INCIDENCE,
    ) -> None:
        _check_positive_int("state_dim", state_dim)
        _check_positive_int("agent_obs_dim", agent_obs_dim)
        super().__init__(n_agents, state_dim, agent_obs_dim)
        _check_positive_int("n_edges", n_edges)
        if not isinstance(self_loops, bool):
            raise TypeError(f"self_loops must be a bool, got {self_loops!r}")
        if not isinstance(incidence, str) or incidence not in INCIDENCE_ACTIVATIONS:
            raise ValueError(f"incidence must be one of {sorted(INCIDENCE_ACTIVATIONS)}, got {incidence!r}")
        self.incidence_activation = INCIDENCE_ACTIVATIONS[incidence]()
        self.incidence_name = incidence
        self.n_edges = n_edges
        self.self_loops = self_loops
        self.incidence = nn.Linear(agent_obs_dim, n_edges)
        total_edges = n_edges + (n_agents if self_loops else 0)
        self.edge_weight_1 = nn.Parameter(th.ones(total_edges))
        self.edge_weight_2 = nn.Parameter(th.ones(total_edges))
        self.qmix = QMixer(n_agents, state_dim, embed_dim=embed_dim, hypernet_embed=hypernet_embed)
        if self_loops:
            self.register_buffer("_eye", th.eye(n_agents), persistent=False)

    def hypergraph(self, agent_obs: th.Tensor) -> th.Tensor:
        """(B, n, obs_dim) observations -> (B, n, n_edges [+ n]) non-negative incidence matrix."""
        h = self.incidence_activation(self.incidence(agent_obs))
        if self.self_loops:
            mean = h.detach().mean()
            h = th.cat([h, (mean * self._eye).expand(h.shape[0], -1, -1)], dim=-1)
        return h

    @staticmethod
    def layer(h: th.Tensor, edge_weight: th.Tensor, inv_edge_degree: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """One normalised hypergraph convolution A = D^-1/2 H |W| B^-1 H^T D^-1/2, as its two diagonal factors.

        The one implementation of the layer: :meth:`convolve` applies A to the agent values (training),
        :meth:`propagation_matrix` assembles the two layers as one matrix (the actor loss's frozen path).

        :param h: (B, n, E) incidence matrix.
        :param edge_weight: (E,) raw hyperedge weights w (|w| is used).
        :param inv_edge_degree: (B, E) B^-1 diagonal, from the detached H.
        :return: D^-1/2 (B, n), from the detached H and |w| as in the reference code (no gradient, so masking the
            zero degrees cannot create NaNs), and |W| B^-1 (B, E).
        """
        w = edge_weight.abs()
        inv_sqrt_vertex_degree = _safe_pow(h.detach() @ w.detach(), -0.5)  # (B, n)
        return inv_sqrt_vertex_degree, w * inv_edge_degree

    @classmethod
    def convolve(cls, x: th.Tensor, h: th.Tensor, edge_weight: th.Tensor, inv_edge_degree: th.Tensor) -> th.Tensor:
        """One hypergraph convolution (:meth:`layer`) of scalar node features.

        :param x: (B, n) node features (agent values).
        :param h: (B, n, E) incidence matrix (gradients flow through it).
        :param edge_weight: (E,) raw hyperedge weights w (|w| is used).
        :param inv_edge_degree: (B, E) B^-1 diagonal, from the detached H.
        :return: (B, n) = D^-1/2 H |W| B^-1 H^T D^-1/2 x.
        """
        inv_sqrt_vertex_degree, edge_scale = cls.layer(h, edge_weight, inv_edge_degree)
        y = inv_sqrt_vertex_degree * x  # (B, n)
        # broadcast-multiply-and-sum instead of bmm: batched (1 x n) @ (n x E) products are slower on CPU, mostly
        # in their backward (docs/BENCHMARKS.md, Training)
        edge = (y.unsqueeze(-1) * h).sum(dim=1) * edge_scale  # (B, E) = B^-1 |W| H^T D^-1/2 x
        return inv_sqrt_vertex_degree * (h * edge.unsqueeze(1)).sum(dim=-1)

    def _hypergraph_and_edge_degree(self, agent_obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """H (B, n, E) and B^-1 (B, E) from the detached H."""
        h = self.hypergraph(agent_obs)
        return h, _safe_pow(h.detach().sum(dim=1), -1.0)

    def refine(self, agent_qs: th.Tensor, agent_obs: th.Tensor) -> th.Tensor:
        """Eq. 17: Q' = HGCN_2(HGCN_1(Q)), (B, n) -> (B, n)."""
        h, inv_edge_degree = self._hypergraph_and_edge_degree(agent_obs)
        x = self.convolve(agent_qs, h, self.edge_weight_1, inv_edge_degree)
        return self.convolve(x, h, self.edge_weight_2, inv_edge_degree)

    def propagation_matrix(self, agent_obs: th.Tensor) -> th.Tensor:
        """The (B, n, n) matrix M of the two layers, Q' = M Q (M = A_2 A_1, each A_l from :meth:`layer`)."""
        h, inv_edge_degree = self._hypergraph_and_edge_degree(agent_obs)
        matrices = []
        for edge_weight in (self.edge_weight_1, self.edge_weight_2):
            inv_sqrt_vertex_degree, edge_scale = self.layer(h, edge_weight, inv_edge_degree)
            scaled = h * inv_sqrt_vertex_degree.unsqueeze(-1)  # D^-1/2 H
            matrices.append(th.bmm(scaled * edge_scale.unsqueeze(1), scaled.transpose(1, 2)))
        return th.bmm(matrices[1], matrices[0])

    def mix(self, agent_qs: th.Tensor, state: th.Tensor, agent_obs: th.Tensor) -> th.Tensor:
        """:return: (B, 1) Q_tot."""
        return self.qmix.mix(self.refine(agent_qs, agent_obs), state)

    def frozen_mix(self, agent_qs: th.Tensor, state: th.Tensor, agent_obs: th.Tensor) -> th.Tensor:
        """Same value as :meth:`mix`, differentiable in ``agent_qs`` only (the mixer's parameters as constants).

        For the actor loss the two convolutions are a fixed linear map of Q: M is built once without autograd and
        the gradient flows through one small (B, n, n) product instead of the (B, n, n_edges) hypergraph operations.
        """
        with th.no_grad():
            propagation = self.propagation_matrix(agent_obs)
            weights = self.qmix.hyper_weights(state)
        refined = (propagation * agent_qs.unsqueeze(1)).sum(dim=-1)  # (B, n): Q'_i = sum_j M_ij Q_j
        return self.qmix.mix_with_weights(refined, weights)


#: The built-in mixers by name (the ``mixer`` argument of the algorithms); ``mixer_class`` takes any :class:`Mixer`.
MIXERS: dict[str, type[Mixer]] = {"hgcn": HGCNMixer, "qmix": QMixer, "vdn": VDNMixer}


def make_mixer(name: str, n_agents: int, state_dim: int, agent_obs_dim: int, **mixer_kwargs: Any) -> Mixer:
    """Build a built-in mixer by name (:data:`MIXERS`), see :func:`build_mixer`.

    :param name: ``"hgcn"``, ``"qmix"`` or ``"vdn"``.
    :param n_agents: Number of agents.
    :param state_dim: Length of the global state.
    :param agent_obs_dim: Length of one agent's observation (HGCN incidence input).
    :param mixer_kwargs: Further arguments of the mixer class: ``embed_dim``, ``hypernet_embed`` (qmix, hgcn),
        ``n_edges``, ``self_loops``, ``incidence`` (hgcn).
    :return: The mixer module.
    :raises ValueError: On an unknown ``name``.
    """
    return build_mixer(MIXERS[check_mixer_name(name)], n_agents, state_dim, agent_obs_dim, mixer_kwargs)


def build_mixer(
    mixer_class: type[Mixer],
    n_agents: int,
    state_dim: int,
    agent_obs_dim: int,
    mixer_kwargs: dict[str, Any] | None = None,
) -> Mixer:
    """Build any :class:`Mixer` subclass as the critic does:
    ``mixer_class(n_agents=..., state_dim=..., agent_obs_dim=..., **mixer_kwargs)``.

    :param mixer_class: A :class:`Mixer` subclass.
    :param n_agents: Number of agents.
    :param state_dim: Length of the global state.
    :param agent_obs_dim: Length of one agent's observation.
    :param mixer_kwargs: Further keyword arguments of the class.
    :return: The mixer module.
    :raises TypeError: If ``mixer_class`` is not a :class:`Mixer` subclass or refuses the keyword arguments.
    :raises ValueError: If ``mixer_kwargs`` sets one of the three sizes (they come from the joint layout).
    """
    check_mixer_class(mixer_class)
    kwargs = dict(mixer_kwargs or {})
    reserved = sorted({"n_agents", "state_dim", "agent_obs_dim"} & set(kwargs))
    if reserved:
        raise ValueError(f"mixer_kwargs must not set {reserved}: they come from the env's joint_layout")
    try:
        return mixer_class(n_agents=n_agents, state_dim=state_dim, agent_obs_dim=agent_obs_dim, **kwargs)
    except TypeError as exc:
        raise TypeError(
            f"{mixer_class.__name__}(n_agents=..., state_dim=..., agent_obs_dim=..., **mixer_kwargs) failed with "
            f"mixer_kwargs={kwargs!r}: {exc}"
        ) from exc
