"""hypnettorch's contract everywhere: targets declare ``param_shapes`` and run ``forward(x, params)``;
one helper groups a batch by robot."""

from __future__ import annotations

import torch

from hyperpolicy.keys import OBS_CONTEXT, OBS_LIMB_MASK
from hyperpolicy.nn import HyperHead, LimbLinear, TargetMLP, group_by_robot
from hyperpolicy.policies import build_policy, make_policy_config


def _batch(B=9, U=3, L=4, C=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    ctx_u = torch.randn(U, L, C, generator=g)
    mask_u = torch.arange(L)[None] < torch.tensor([2, 4, 3])[:U, None]
    idx = torch.tensor([2, 0, 0, 1, 2, 2, 1, 0, 2])[:B]
    return ctx_u[idx], mask_u[idx], idx


def test_group_by_robot_finds_robots_and_pads_back_exactly():
    ctx, mask, idx = _batch()
    groups = group_by_robot(ctx, mask)
    assert groups.num_robots == 3
    # samples of one robot share a group, different robots do not; first is the first sample of each
    assert all((groups.inverse[i] == groups.inverse[j]) == (idx[i] == idx[j]) for i in range(9) for j in range(9))
    assert torch.equal(groups.inverse[groups.first], torch.arange(3))
    assert all(int(groups.first[u]) == int(torch.nonzero(groups.inverse == u)[0]) for u in range(3))
    x = torch.randn(9, 4, 6)
    padded = groups.pad(x)  # (U, C, L, 6): C = 4 samples of robot 2
    assert padded.shape == (3, 4, 4, 6)
    counts = torch.bincount(groups.inverse)
    for u in range(3):  # each robot's block holds its samples in batch order, then zeros
        torch.testing.assert_close(padded[u, : counts[u]], x[groups.inverse == u], rtol=0, atol=0)
        assert not padded[u, counts[u]:].any()
    assert torch.equal(groups.unpad(padded), x)
    # the same context with another limb mask is another robot
    assert group_by_robot(ctx[:2], torch.stack([mask[1], ~mask[1]])).num_robots == 2


def test_targets_run_on_what_a_head_generates_for_their_param_shapes():
    torch.manual_seed(0)
    mlp = TargetMLP([6, 8, 3], prefix="h", weight_init="normal", bias_init="zeros", last_activation=True)
    assert list(mlp.param_shapes) == ["h0.weight", "h0.bias", "h1.weight", "h1.bias"]
    params = HyperHead(4, mlp.param_shapes)(torch.randn(2, 4))
    assert all(params[k].shape == (2, *s.shape) for k, s in mlp.param_shapes.items())
    assert not params["h0.bias"].any() and params["h0.weight"].std() > 0  # zeros / N(0, 1/fan_in) biases
    x = torch.randn(2, 5, 6)
    y = mlp(x, params)
    ref = torch.relu(torch.relu(x @ params["h0.weight"].transpose(1, 2)) @ params["h1.weight"].transpose(1, 2))
    torch.testing.assert_close(y, ref)  # ReLU after the last layer too; zero biases
    lin = LimbLinear(6, 3)
    w, b = torch.randn(2, 4, 3, 6), torch.randn(2, 4, 3)
    xs = torch.randn(2, 4, 6)
    ref = torch.stack([torch.stack([xs[n, limb] @ w[n, limb].T + b[n, limb] for limb in range(4)]) for n in range(2)])
    torch.testing.assert_close(lin(xs, {"weight": w, "bias": b}), ref)
    blocks = torch.randn(2, 7, 4, 6)  # (N, C, L, in): C samples per parameter set
    torch.testing.assert_close(lin(blocks, {"weight": w, "bias": b})[:, 3], lin(blocks[:, 3], {"weight": w, "bias": b}))


def test_policy_hypernetworks_generate_their_targets_param_shapes():
    L = 12
    cfg = make_policy_config("modumorph", d_model=16, n_layers=1, n_heads=2, d_ff=32, hn_hidden=8, fa_hidden=8)
    actor = build_policy("modumorph", cfg).actor
    obs = {OBS_CONTEXT: torch.randn(3, L, 35), OBS_LIMB_MASK: torch.ones(3, L, dtype=torch.bool)}
    params, _, groups = actor.generate(obs, ~obs[OBS_LIMB_MASK])
    for name, target in actor.hn_targets.items():
        for k, spec in target.param_shapes.items():
            assert params[name][k].shape == (groups.num_robots, L, *spec.shape), (name, k)
    hd = build_policy("hyperdistill", make_policy_config("hyperdistill", base_hidden=(16, 16, 8), embed_dim=8,
                                                         encoder_ff=16)).actor
    gen = hd.generate(obs[OBS_CONTEXT], obs[OBS_LIMB_MASK])
    assert {k: tuple(v.shape[1:]) for k, v in gen.items()} == hd.base.param_shapes
    assert set(hd.base.param_shapes) == {"in.weight", "in.bias", "out.weight", "out.bias",
                                         "h0.weight", "h0.bias", "h1.weight", "h1.bias"}
