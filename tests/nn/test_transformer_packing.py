"""The encoder skips padded tokens (``packed``) without changing the real tokens' outputs or gradients."""

from __future__ import annotations

import pytest
import torch

from hyperpolicy.nn.transformer import Packing, TransformerEncoder


def batch(B=64, L=12, D=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = torch.randint(1, L + 1, (B,), generator=g)
    n[0] = L  # one robot without padding
    pad = torch.arange(L)[None] >= n[:, None]  # (B, L) True = padded
    return torch.randn(B, L, D, generator=g, requires_grad=True), pad


def test_packing_round_trip():
    x, pad = batch()
    p = Packing(pad)
    packed = p.pack(x)
    assert packed.shape == (int((~pad).sum()), x.shape[-1])
    back = p.unpack(packed)
    assert torch.equal(back[~pad], x[~pad])
    assert torch.count_nonzero(back[pad]) == 0


@pytest.mark.parametrize("qk_dim", [None, 16], ids=["self-attention", "fixed-attention"])
def test_packed_equals_padded_on_real_tokens(qk_dim):
    torch.manual_seed(0)
    enc = TransformerEncoder(32, 2, 2, 64, 0.0, qk_dim=qk_dim)
    x, pad = batch()
    qk = torch.randn(*pad.shape, qk_dim, requires_grad=True) if qk_dim else None
    real = ~pad
    padded = enc(x, pad, qk, packed=False)
    packed = enc(x, pad, qk, packed=True)
    torch.testing.assert_close(packed[real], padded[real], rtol=1e-5, atol=1e-6)
    assert torch.count_nonzero(packed[pad]) == 0
    assert padded[pad].abs().sum() > 0  # the padded computation does fill padded tokens: packing is a change

    inputs = [x] + ([qk] if qk_dim else [])
    weights = torch.randn_like(padded[real])
    g_padded = torch.autograd.grad((padded[real] * weights).sum(), inputs + list(enc.parameters()))
    g_packed = torch.autograd.grad((packed[real] * weights).sum(), inputs + list(enc.parameters()))
    for a, b in zip(g_padded, g_packed):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)


def test_precomputed_attention_packed():
    """ModuMorph passes the per-robot fixed attention: packed and padded agree with it too."""
    torch.manual_seed(1)
    enc = TransformerEncoder(32, 2, 2, 64, 0.0, qk_dim=16)
    x, pad = batch(B=16)
    attn = enc.attention_weights(torch.randn(*pad.shape, 16), pad)
    a, b = enc(x, pad, attn=attn, packed=False), enc(x, pad, attn=attn, packed=True)
    torch.testing.assert_close(b[~pad], a[~pad], rtol=1e-5, atol=1e-6)


def test_default_packs_only_padded_batches():
    enc = TransformerEncoder(32, 1, 2, 64, 0.0).eval()
    x, pad = batch(B=8)
    with torch.no_grad():
        out = enc(x, pad)
        assert torch.count_nonzero(out[pad]) == 0  # default: packed
        no_pad = torch.zeros_like(pad)
        torch.testing.assert_close(enc(x, no_pad), enc(x, no_pad, packed=False), rtol=0, atol=0)
