"""Mixers: monotonicity, VDN = sum, HGCN numerics on degenerate hypergraphs, shapes, names."""

from __future__ import annotations

import math

import pytest
import torch as th

from sb3_hcmix.mixers import (
    MIXER_NAMES,
    MIXERS,
    HGCNMixer,
    Mixer,
    QMixer,
    VDNMixer,
    build_mixer,
    check_mixer_name,
    make_mixer,
)

OBS_DIM, STATE_DIM = 6, 9


def _inputs(batch: int, n: int, seed: int = 0) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    gen = th.Generator().manual_seed(seed)
    qs = th.randn(batch, n, generator=gen) * 3.0
    state = th.rand(batch, STATE_DIM, generator=gen)
    obs = th.rand(batch, n, OBS_DIM, generator=gen)
    return qs, state, obs


def _mixer(name: str, n: int, seed: int = 0, **kwargs) -> th.nn.Module:
    th.manual_seed(seed)
    return make_mixer(name, n, STATE_DIM, OBS_DIM, **kwargs)


def _grad_wrt_qs(mixer: th.nn.Module, qs: th.Tensor, state: th.Tensor, obs: th.Tensor) -> th.Tensor:
    qs = qs.clone().requires_grad_(True)
    q_tot = mixer(qs, state, obs)
    (grad,) = th.autograd.grad(q_tot.sum(), qs)
    return grad


@pytest.mark.parametrize("name", MIXER_NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_monotone_in_every_agent_value(name: str, seed: int) -> None:
    mixer = _mixer(name, 5, seed=seed)
    qs, state, obs = _inputs(64, 5, seed=seed)
    grad = _grad_wrt_qs(mixer, qs, state, obs)
    assert th.isfinite(grad).all()
    assert (grad >= 0).all(), f"{name}: dQ_tot/dQ_i has negative entries {grad.min().item()}"
    # and strictly positive somewhere: the mixer actually uses the agent values
    assert (grad > 0).any()


@pytest.mark.parametrize("name", ["qmix", "hgcn"])
def test_monotone_after_random_weight_perturbation(name: str) -> None:
    """Monotonicity is structural (abs/ReLU), not an accident of the initialisation."""
    mixer = _mixer(name, 4, seed=3, **({"self_loops": True} if name == "hgcn" else {}))
    with th.no_grad():
        for p in mixer.parameters():
            p.add_(th.randn_like(p) * 2.0)
    qs, state, obs = _inputs(128, 4, seed=4)
    assert (_grad_wrt_qs(mixer, qs, state, obs) >= 0).all()


def test_monotone_increasing_q_increases_q_tot() -> None:
    mixer = _mixer("hgcn", 4, seed=5)
    qs, state, obs = _inputs(32, 4, seed=5)
    with th.no_grad():
        base = mixer(qs, state, obs)
        for i in range(4):
            bumped = qs.clone()
            bumped[:, i] += 1.0
            assert (mixer(bumped, state, obs) >= base - 1e-5).all()


def test_vdn_is_the_sum() -> None:
    qs, state, obs = _inputs(16, 7)
    mixer = VDNMixer(7)
    th.testing.assert_close(mixer(qs, state, obs), qs.sum(dim=1, keepdim=True))
    assert list(mixer.parameters()) == []


@pytest.mark.parametrize("name", MIXER_NAMES)
@pytest.mark.parametrize("n_agents", [1, 2, 14])
def test_shapes(name: str, n_agents: int) -> None:
    mixer = _mixer(name, n_agents)
    for batch in (1, 33):
        qs, state, obs = _inputs(batch, n_agents)
        out = mixer(qs, state, obs)
        assert out.shape == (batch, 1)
        assert th.isfinite(out).all()


def _degenerate_hgcn(mode: str, self_loops: bool = False, incidence: str = "relu") -> HGCNMixer:
    mixer = _mixer("hgcn", 4, self_loops=self_loops, incidence=incidence)
    assert isinstance(mixer, HGCNMixer)
    with th.no_grad():
        if mode == "all_zero":  # every incidence row is zero: no vertex is in any hyperedge
            mixer.incidence.weight.zero_()
            mixer.incidence.bias.zero_()
        elif mode == "negative":  # ReLU kills everything
            mixer.incidence.weight.fill_(-1.0)
            mixer.incidence.bias.fill_(-1.0)
        elif mode == "half_empty":  # half of the hyperedges are empty, the others connect everyone
            mixer.incidence.weight.zero_()
            mixer.incidence.bias.zero_()
            mixer.incidence.bias[: mixer.n_edges // 2] = 1.0
        elif mode == "one_isolated_agent":  # hyperedges read obs[0]; agent 0 observes 0 there -> all-zero row
            mixer.incidence.weight.zero_()
            mixer.incidence.weight[:, 0] = 1.0
            mixer.incidence.bias.zero_()
    return mixer


@pytest.mark.parametrize("self_loops", [False, True])
@pytest.mark.parametrize("mode", ["all_zero", "negative", "half_empty", "one_isolated_agent"])
def test_hgcn_finite_on_degenerate_hypergraphs(mode: str, self_loops: bool) -> None:
    mixer = _degenerate_hgcn(mode, self_loops=self_loops)
    qs, state, obs = _inputs(8, 4)
    obs = obs.clone()
    obs[:, 0, 0] = 0.0
    qs = qs.clone().requires_grad_(True)
    out = mixer(qs, state, obs)
    assert th.isfinite(out).all()
    out.sum().backward()
    assert th.isfinite(qs.grad).all()
    assert (qs.grad >= 0).all()
    for name, p in mixer.named_parameters():
        assert p.grad is None or th.isfinite(p.grad).all(), name
    if mode in ("all_zero", "negative") and not self_loops:
        # no hyperedge: the refined values are 0 and Q_tot is V(s) alone
        th.testing.assert_close(mixer.refine(qs.detach(), obs), th.zeros_like(qs))
    if mode == "one_isolated_agent" and not self_loops:
        assert (qs.grad[:, 0] == 0).all()


@pytest.mark.parametrize("mode", ["negative", "one_isolated_agent"])
def test_softplus_incidence_never_cuts_an_agent_out(mode: str) -> None:
    """Where a ReLU incidence has an all-zero row (the agent gets no gradient), softplus keeps every slope > 0."""
    qs, state, obs = _inputs(8, 4)
    obs = obs.clone()
    obs[:, 0, 0] = 0.0
    relu_grad = _grad_wrt_qs(_degenerate_hgcn(mode, incidence="relu"), qs, state, obs)
    softplus_grad = _grad_wrt_qs(_degenerate_hgcn(mode, incidence="softplus"), qs, state, obs)
    assert (relu_grad[:, 0] == 0).all()
    assert (softplus_grad > 0).all()
    assert th.isfinite(softplus_grad).all()


def test_hgcn_incidence_is_validated_and_softplus_by_default() -> None:
    mixer = _mixer("hgcn", 3)
    assert isinstance(mixer, HGCNMixer) and mixer.incidence_name == "softplus"
    with pytest.raises(ValueError, match="incidence"):
        _mixer("hgcn", 3, incidence="tanh")


def test_hgcn_matches_dense_formula() -> None:
    """The batched implementation equals D^-1/2 H W B^-1 H^T D^-1/2 x written with dense matrices."""
    mixer = _mixer("hgcn", 5, seed=7)
    with th.no_grad():
        mixer.edge_weight_1.uniform_(-2, 2)
        mixer.edge_weight_2.uniform_(-2, 2)
    qs, state, obs = _inputs(6, 5, seed=7)
    h = mixer.hypergraph(obs)

    def dense(x: th.Tensor, w: th.Tensor) -> th.Tensor:
        w_mat = th.diag(w.abs())
        b = th.diag_embed(h.sum(1))
        d = th.diag_embed((h @ w_mat).sum(-1))
        b_inv = th.where(b > 0, 1.0 / b, th.zeros_like(b))
        d_is = th.where(d > 0, d.clamp_min(1e-30).rsqrt(), th.zeros_like(d))
        a = d_is @ h @ w_mat @ b_inv @ h.transpose(1, 2) @ d_is
        return (a @ x.unsqueeze(-1)).squeeze(-1)

    expected = dense(dense(qs, mixer.edge_weight_1), mixer.edge_weight_2)
    th.testing.assert_close(mixer.refine(qs, obs), expected, rtol=1e-5, atol=1e-5)


def test_hgcn_edge_weights_start_at_one_and_learn() -> None:
    mixer = _mixer("hgcn", 3)
    assert th.equal(mixer.edge_weight_1.detach(), th.ones(32))
    assert th.equal(mixer.edge_weight_2.detach(), th.ones(32))
    qs, state, obs = _inputs(16, 3)
    mixer(qs, state, obs).sum().backward()
    assert mixer.edge_weight_1.grad is not None and mixer.incidence.weight.grad is not None
    assert (mixer.edge_weight_1.grad != 0).any()


def test_hgcn_self_loops_add_n_edges() -> None:
    mixer = _mixer("hgcn", 4, n_edges=8, self_loops=True)
    _, _, obs = _inputs(3, 4)
    assert mixer.hypergraph(obs).shape == (3, 4, 8 + 4)
    assert mixer.edge_weight_1.shape == (12,)


def test_qmix_sizes() -> None:
    mixer = QMixer(3, STATE_DIM)
    assert (mixer.embed_dim, mixer.hypernet_embed) == (32, 64)
    assert mixer.hyper_w_1.out_features == 32 * 3


@pytest.mark.parametrize("bad", ["mlp", "QMIX", "", None, 3])
def test_unknown_mixer_name_raises(bad) -> None:
    with pytest.raises(ValueError, match=r"mixer must be one of \['hgcn', 'qmix', 'vdn'\]"):
        make_mixer(bad, 3, STATE_DIM, OBS_DIM)
    with pytest.raises(ValueError, match="mixer"):
        check_mixer_name(bad)


@pytest.mark.parametrize("name", MIXER_NAMES)
@pytest.mark.parametrize("self_loops", [False, True])
def test_frozen_forward_equals_forward_in_value_and_agent_gradient(name: str, self_loops: bool) -> None:
    """The actor loss uses frozen_forward: the same Q_tot and dQ_tot/dQ_i, and no gradient to the mixer."""
    kwargs = {"self_loops": self_loops} if name == "hgcn" else {}
    mixer = _mixer(name, 6, seed=11, **kwargs)
    with th.no_grad():
        for p in mixer.parameters():
            p.add_(th.randn_like(p) * 0.3)
    qs, state, obs = _inputs(32, 6, seed=11)
    grad = _grad_wrt_qs(mixer, qs, state, obs)
    q = qs.clone().requires_grad_(True)
    frozen = mixer.frozen_forward(q, state, obs)
    th.testing.assert_close(frozen, mixer(qs, state, obs), rtol=1e-5, atol=1e-5)
    frozen.sum().backward()
    th.testing.assert_close(q.grad, grad, rtol=1e-5, atol=1e-5)
    assert all(p.grad is None for p in mixer.parameters())


@pytest.mark.parametrize("mode", ["all_zero", "half_empty", "one_isolated_agent"])
def test_hgcn_propagation_matrix_is_finite_and_non_negative(mode: str) -> None:
    mixer = _degenerate_hgcn(mode)
    _, _, obs = _inputs(8, 4)
    obs = obs.clone()
    obs[:, 0, 0] = 0.0
    m = mixer.propagation_matrix(obs)
    assert m.shape == (8, 4, 4) and th.isfinite(m).all() and (m >= 0).all()


# ---------------------------------------------------------------------------------------------- Mixer base, own mixers
class PositiveWeightedSum(Mixer):
    """A user's mixer: Q_tot = sum_i softplus(w_i) Q_i + b (monotone)."""

    def __init__(self, n_agents: int, state_dim: int, agent_obs_dim: int, bias: float = 0.0) -> None:
        super().__init__(n_agents)
        self.w = th.nn.Parameter(th.zeros(n_agents))
        self.bias = bias

    def mix(self, agent_qs, state=None, agent_obs=None):
        return (th.nn.functional.softplus(self.w) * agent_qs).sum(dim=-1, keepdim=True) + self.bias


def test_builtin_mixers_are_mixer_subclasses_by_name() -> None:
    assert set(MIXERS) == set(MIXER_NAMES) and all(issubclass(c, Mixer) for c in MIXERS.values())
    assert type(make_mixer("qmix", 3, STATE_DIM, OBS_DIM, embed_dim=8)) is QMixer
    mixer = build_mixer(PositiveWeightedSum, 3, STATE_DIM, OBS_DIM, {"bias": 1.0})
    qs, state, obs = _inputs(4, 3)
    th.testing.assert_close(mixer(qs, state, obs), qs.sum(1, keepdim=True) * math.log(2.0) + 1.0)


def test_mixer_base_checks_shapes() -> None:
    mixer = _mixer("hgcn", 3)
    qs, state, obs = _inputs(4, 3)
    with pytest.raises(ValueError, match=r"agent_qs must have shape \(B, 3\), got \(4, 2\)"):
        mixer(qs[:, :2], state, obs)
    with pytest.raises(ValueError, match=r"state must have shape \(4, 9\), got \(4, 8\)"):
        mixer(qs, state[:, :8], obs)
    with pytest.raises(ValueError, match=r"agent_obs must have shape \(4, 3, 6\), got None"):
        mixer.frozen_forward(qs, state, None)
    VDNMixer(3)(qs)  # the sum reads neither state nor observations
    with pytest.raises(NotImplementedError, match="must implement mix"):
        Mixer(3)(qs)


def test_build_mixer_errors() -> None:
    with pytest.raises(TypeError, match="mixer_class must be a subclass of sb3_hcmix.mixers.Mixer"):
        build_mixer(th.nn.Linear, 3, STATE_DIM, OBS_DIM)
    with pytest.raises(ValueError, match=r"mixer_kwargs must not set \['n_agents'\]"):
        build_mixer(QMixer, 3, STATE_DIM, OBS_DIM, {"n_agents": 4})
    with pytest.raises(TypeError, match="PositiveWeightedSum.*mixer_kwargs=\\{'scale': 2\\}"):
        build_mixer(PositiveWeightedSum, 3, STATE_DIM, OBS_DIM, {"scale": 2})


def test_an_own_mixer_class_trains_saves_and_loads(tmp_path) -> None:
    from env import AeBSConfig, MultiAeBSJointEnv
    from sb3_hcmix import HCMIXDDPG, VDNDDPG

    env = MultiAeBSJointEnv(AeBSConfig(n_aebs=3, n_ues=20, max_steps=10))
    model = VDNDDPG("MlpPolicy", env, mixer_class=PositiveWeightedSum, mixer_kwargs={"bias": 0.5}, learning_starts=20,
                    batch_size=8, seed=0, policy_kwargs=dict(net_arch=[8]))
    assert type(model.mixer) is PositiveWeightedSum and model.mixer.bias == 0.5
    assert model.policy_kwargs["mixer"] is None
    before = model.mixer.w.detach().clone()
    model.learn(40)
    assert not th.equal(model.mixer.w.detach(), before)  # trained with the critic
    model.save(tmp_path / "m.zip")
    loaded = VDNDDPG.load(tmp_path / "m.zip", device="cpu")  # a custom mixer loads with any of the classes
    assert type(loaded.mixer) is PositiveWeightedSum and th.equal(loaded.mixer.w, model.mixer.w)
    with pytest.raises(ValueError, match="pass mixer \\(a name\\) or mixer_class, not both"):
        HCMIXDDPG("MlpPolicy", env, mixer="qmix", mixer_class=PositiveWeightedSum)
    with pytest.raises(TypeError, match="mixer_class must be a subclass"):
        HCMIXDDPG("MlpPolicy", env, mixer_class=dict)
    # a built-in by name takes mixer_kwargs over the policy's named arguments
    model = HCMIXDDPG("MlpPolicy", env, mixer_kwargs={"n_edges": 5}, seed=0)
    assert model.mixer.n_edges == 5 and model.policy_kwargs["mixer"] == "hgcn"
