"""Exact-math tests of the shared hypernetwork building blocks."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from hyperpolicy.nn import HyperHead, ParamSpec, TargetMLP, batched_linear
from hyperpolicy.nn.flops import count_params, measured_flops, mlp_flops


def test_bias_hyperinit_generates_one_shared_network():
    torch.manual_seed(0)
    target = TargetMLP([5, 8, 3])
    head = HyperHead(16, target.param_shapes, bias_hyperinit=True)
    params = head(torch.randn(4, 16))
    for name, p in params.items():
        assert p.shape == (4, *target.param_shapes[name].shape)
        assert torch.equal(p[0].expand_as(p), p), f"{name} differs across contexts at init"
    # biases of the heads follow the target layer's init: U(-1/sqrt(fan_in), 1/sqrt(fan_in))
    w0 = params["l0.weight"][0]
    assert w0.abs().max() <= 1 / math.sqrt(5) and w0.std() > 0.1 / math.sqrt(5)


def test_generated_mlp_equals_plain_linear_layers():
    torch.manual_seed(1)
    target = TargetMLP([6, 10, 4])
    ref = nn.Sequential(nn.Linear(6, 10), nn.ReLU(), nn.Linear(10, 4))
    params = {"l0.weight": ref[0].weight[None], "l0.bias": ref[0].bias[None],
              "l1.weight": ref[2].weight[None], "l1.bias": ref[2].bias[None]}
    x = torch.randn(1, 7, 6)
    torch.testing.assert_close(target(x, params), ref(x), rtol=0, atol=1e-6)


def test_head_is_linear_in_normalised_context():
    torch.manual_seed(2)
    head = HyperHead(9, {"w": (2, 3)}, bias_hyperinit=False, normalize_context=True)
    c = torch.randn(3, 9)
    lin = head.heads["w"]
    expected = (c / 3.0) @ lin.weight.T + lin.bias
    torch.testing.assert_close(head(c)["w"], expected.reshape(3, 2, 3))


def test_chunked_heads_share_weights_across_chunks():
    head = HyperHead(8, {"a.weight": (4, 2)}, chunks=5, index_dim=3, bias_hyperinit=False)
    out = head(torch.randn(2, 8))["a.weight"]
    assert out.shape == (2, 5, 4, 2)
    assert count_params(head) == 5 * 3 + (8 + 3 + 1) * 8  # index embedding + one shared head
    assert head.num_generated == 5 * 8


def test_batched_linear_per_sample_weights():
    x = torch.randn(3, 2, 4)
    w = torch.randn(3, 5, 4)
    b = torch.randn(3, 5)
    y = batched_linear(x, w, b)
    for i in range(3):
        torch.testing.assert_close(y[i], x[i] @ w[i].T + b[i])
    with pytest.raises(ValueError, match="weight sets"):
        batched_linear(x, w[:2], b[:2])


def test_param_spec_rejects_unknown_init_and_bad_head_input():
    with pytest.raises(ValueError, match="unknown init"):
        ParamSpec((2,), "xavier").sample()
    head = HyperHead(4, {"w": (2,)})
    with pytest.raises(ValueError, match=r"expected context \(B, 4\)"):
        head(torch.randn(2, 5))


def test_analytic_flops_match_the_counter():
    target = TargetMLP([100, 256, 256, 12])
    head = HyperHead(8, target.param_shapes)
    params = head(torch.randn(1, 8))
    x = torch.randn(1, 1, 100)
    assert measured_flops(lambda: target(x, params)) == mlp_flops([100, 256, 256, 12])
    ref = nn.Sequential(nn.Linear(100, 256), nn.ReLU(), nn.Linear(256, 12))
    assert measured_flops(lambda: ref(torch.randn(7, 100))) == mlp_flops([100, 256, 12], rows=7)


def test_transformer_flops_match_the_counter():
    from hyperpolicy.nn.flops import transformer_flops
    from hyperpolicy.policies import build_policy, make_policy_config, policy_cost

    torch.manual_seed(0)
    cfg = make_policy_config("metamorph_star", d_model=16, n_layers=2, n_heads=2, d_ff=32)
    policy = build_policy("metamorph_star", cfg)
    L = cfg.max_limbs
    obs = {"proprioceptive": torch.randn(1, L, 17), "context": torch.randn(1, L, 35),
           "limb_mask": torch.ones(1, L, dtype=torch.bool), "action_mask": torch.ones(1, 2 * L, dtype=torch.bool)}
    analytic = transformer_flops(L, 16, 32, 2, 17 + 35, 2)
    cost = policy_cost(policy, obs)
    assert cost["step_flops"] == analytic
    assert cost["generation_flops"] == 0
    mm = build_policy("modumorph", make_policy_config("modumorph", d_model=16, n_layers=2, n_heads=2, d_ff=32))
    mm_cost = policy_cost(mm, obs)
    assert mm_cost["generation_flops"] > 0 and mm_cost["actor_params"] > cost["actor_params"]


def test_fixed_attention_flops_match_the_counter():
    """ModuMorph fixed attention: q/k come from a context embedding of width qk_dim (``transformer_flops``'s
    qk_dim branch) and are computed once per robot; per step only softmax(QK) @ V of the scores remains."""
    from hyperpolicy.distill.cost import transformer_analytic_flops
    from hyperpolicy.nn.flops import transformer_flops
    from hyperpolicy.policies import build_policy, make_policy_config

    torch.manual_seed(0)
    cfg = make_policy_config("modumorph", d_model=16, n_layers=2, n_heads=2, d_ff=32, fa=True, hn=False, fa_hidden=8)
    policy = build_policy("modumorph", cfg)
    L, d, fa_hidden = cfg.max_limbs, 16, 8
    obs = {"proprioceptive": torch.randn(1, L, 17), "context": torch.randn(1, L, 35),
           "limb_mask": torch.ones(1, L, dtype=torch.bool), "action_mask": torch.ones(1, 2 * L, dtype=torch.bool)}
    fa_context = mlp_flops([35, fa_hidden, fa_hidden, fa_hidden], rows=L)  # the context encoder of the q/k
    # a whole forward pass regenerates the attention: the qk_dim branch plus the context encoder
    whole = transformer_flops(L, d, 32, 2, 17 + 35, 2, qk_dim=fa_hidden)
    assert measured_flops(lambda: policy.action_mean(obs)) == whole + fa_context
    qk = 2 * (2 * fa_hidden * d * L)  # per layer: q and k projections from the fa_hidden embedding
    scores = 2 * L * L * d  # per layer: Q K^T (the softmax(.) @ V product stays per step)
    assert transformer_analytic_flops(cfg, fa=True) == whole - 2 * (qk + scores)
    pad = ~obs["limb_mask"]
    generation = measured_flops(lambda: policy.actor.generate(obs, pad))
    assert generation == fa_context + 2 * (qk + scores)
    assert measured_flops(lambda: policy.action_mean(obs)) - generation == transformer_analytic_flops(cfg, fa=True)
