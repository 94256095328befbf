"""The functional Transformer target (nn.TargetTransformer) and DirectParams: exact maths."""

from __future__ import annotations

import torch
from torch import nn

from hyperpolicy.nn import DirectParams, HyperHead, TargetTransformer


def _torch_reference(tt: TargetTransformer, params: dict[str, torch.Tensor]) -> nn.Module:
    """torch's own pre-LN encoder stack with the same (shared) tensors."""
    layers = []
    for i in range(tt.n_layers):
        layer = nn.TransformerEncoderLayer(tt.d_model, tt.n_heads, tt.d_ff, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        q = f"layers.{i}"
        with torch.no_grad():
            layer.norm1.weight.copy_(params[f"{q}.ln1.weight"])
            layer.norm1.bias.copy_(params[f"{q}.ln1.bias"])
            layer.self_attn.in_proj_weight.copy_(params[f"{q}.qkv.weight"])
            layer.self_attn.in_proj_bias.copy_(params[f"{q}.qkv.bias"])
            layer.self_attn.out_proj.weight.copy_(params[f"{q}.out.weight"])
            layer.self_attn.out_proj.bias.copy_(params[f"{q}.out.bias"])
            layer.norm2.weight.copy_(params[f"{q}.ln2.weight"])
            layer.norm2.bias.copy_(params[f"{q}.ln2.bias"])
            layer.linear1.weight.copy_(params[f"{q}.ff1.weight"])
            layer.linear1.bias.copy_(params[f"{q}.ff1.bias"])
            layer.linear2.weight.copy_(params[f"{q}.ff2.weight"])
            layer.linear2.bias.copy_(params[f"{q}.ff2.bias"])
        layers.append(layer)
    norm = nn.LayerNorm(tt.d_model)
    with torch.no_grad():
        norm.weight.copy_(params["ln.weight"])
        norm.bias.copy_(params["ln.bias"])
    return nn.ModuleList([*layers, norm]).eval()


def _random_params(tt: TargetTransformer, g: torch.Generator) -> dict[str, torch.Tensor]:
    # random norms too (not just ones/zeros), so a wrong affine would show
    return {k: torch.randn(s.shape, generator=g) * 0.3 for k, s in tt.param_shapes.items()}


def test_matches_torch_encoder_with_padding():
    g = torch.Generator().manual_seed(0)
    tt = TargetTransformer(16, 2, 4, 24)
    params = _random_params(tt, g)
    ref = _torch_reference(tt, params)
    x = torch.randn(3, 5, 16, generator=g)
    pad = torch.tensor([[False] * 5, [False, False, False, True, True], [False] * 4 + [True]])
    y = tt(x, params, key_padding_mask=pad)
    with torch.no_grad():
        h = x
        for layer in ref[:-1]:
            h = layer(h, src_key_padding_mask=pad)
        h = ref[-1](h)
    keep = ~pad  # torch may zero padded rows on its fast path; compare real tokens
    torch.testing.assert_close(y[keep], h[keep], atol=1e-5, rtol=1e-5)


def test_per_sample_params_equal_per_sample_runs():
    g = torch.Generator().manual_seed(1)
    tt = TargetTransformer(8, 1, 2, 16)
    sets = [_random_params(tt, g) for _ in range(3)]
    batched = {k: torch.stack([s[k] for s in sets]) for k in sets[0]}  # (3, *shape)
    x = torch.randn(3, 4, 8, generator=g)
    y = tt(x, batched)
    for i in range(3):
        torch.testing.assert_close(y[i: i + 1], tt(x[i: i + 1], sets[i]), atol=1e-6, rtol=1e-6)


def test_attn_mask_blocks_keys():
    g = torch.Generator().manual_seed(2)
    tt = TargetTransformer(8, 2, 2, 16)
    params = _random_params(tt, g)
    mask = torch.zeros(4, 4, dtype=torch.bool)
    mask[:3, 3] = True  # nobody but token 3 sees token 3
    x = torch.randn(1, 4, 8, generator=g)
    x2 = x.clone()
    x2[0, 3] += torch.randn(8, generator=g)
    y, y2 = tt(x, params, attn_mask=mask), tt(x2, params, attn_mask=mask)
    torch.testing.assert_close(y[0, :3], y2[0, :3])
    assert not torch.allclose(y[0, 3], y2[0, 3])
    assert not torch.allclose(tt(x, params)[0, :3], tt(x2, params)[0, :3])  # without the mask it leaks


def test_direct_params_follow_the_specs_and_match_bias_hyperinit():
    tt = TargetTransformer(8, 1, 2, 16, prefix="tf.")
    direct = DirectParams(tt.param_shapes, generator=torch.Generator().manual_seed(3))
    p = direct.params()
    assert list(p) == list(tt.param_shapes)
    assert all(p[k].shape == s.shape for k, s in tt.param_shapes.items())
    assert torch.equal(p["tf.ln.weight"], torch.ones(8)) and torch.equal(p["tf.layers.0.ln1.bias"], torch.zeros(8))
    bound = 1 / 8**0.5
    assert p["tf.layers.0.qkv.weight"].abs().max() <= bound
    # a HyperHead with Bias-HyperInit drawn from the same generator state generates exactly these tensors
    head = HyperHead(4, tt.param_shapes, bias_hyperinit=True, generator=torch.Generator().manual_seed(3))
    gen = head(torch.randn(2, 4))
    for k in p:
        torch.testing.assert_close(gen[k][0], p[k].detach())
        torch.testing.assert_close(gen[k][1], p[k].detach())
