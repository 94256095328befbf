"""The diffusion action head: DDPM maths exactly, and each policy with head=diffusion."""

from __future__ import annotations

import pytest
import torch

from hyperpolicy import keys
from hyperpolicy.nn.diffusion import DDPMSchedule, sinusoidal_embedding
from hyperpolicy.vla.policies import load_policy

from .test_policies import IMG, NAMES, NO_AUG, make_batch, tiny
from .vla_data import set_random_stats


def test_cosine_schedule_and_forward_process():
    sch = DDPMSchedule(20)
    ab = sch.alpha_bar
    assert ab.shape == (20,) and (ab[1:] < ab[:-1]).all() and 0.9 < ab[0] < 1 and ab[-1] < 0.01
    torch.testing.assert_close(ab, torch.cumprod(1 - sch.betas, 0))
    x0 = torch.randn(5, 3)
    noise = torch.randn(5, 3)
    t = torch.tensor([0, 3, 7, 12, 19])
    x_t = sch.q_sample(x0, t, noise)
    expected = ab[t].float().sqrt()[:, None] * x0 + (1 - ab[t].float()).sqrt()[:, None] * noise
    torch.testing.assert_close(x_t, expected)
    torch.testing.assert_close(sch.predict_x0(x_t, t, noise), x0.clamp(-5, 5), atol=1e-4, rtol=1e-4)


def test_sampling_with_the_true_noise_recovers_x0():
    """An oracle that knows x0 predicts the exact noise at every step; the DDPM chain then ends at x0."""
    sch = DDPMSchedule(20, clip=None)
    x0 = torch.randn(4, 6, dtype=torch.float64)

    def oracle(x_t, t):
        ab = sch.alpha_bar[t][:, None]
        return (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()

    out = sch.sample(oracle, (4, 6), generator=torch.Generator().manual_seed(0)).double()
    torch.testing.assert_close(out, x0, atol=1e-4, rtol=1e-4)


def test_posterior_step_matches_the_closed_form():
    """One step's mean and variance are those of q(x_{t-1} | x_t, x0) (checked by Monte Carlo on one scalar)."""
    sch = DDPMSchedule(10, clip=None)
    t = torch.full((200_000,), 5)
    x0, x_t = torch.full((200_000, 1), 0.7), torch.full((200_000, 1), -0.3)
    ab, ab_prev = sch.alpha_bar[5], sch.alpha_bar[4]
    eps = (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()
    g = torch.Generator().manual_seed(1)
    out = sch.step(x_t, t, eps.float(), torch.randn(x_t.shape, generator=g))
    var = sch.betas[5] * (1 - ab_prev) / (1 - ab)
    # q(x_{t-1} | x_t, x0) from Bayes' rule with x_{t-1} ~ N(sqrt(ab_prev) x0, 1 - ab_prev) and
    # x_t | x_{t-1} ~ N(sqrt(alpha_t) x_{t-1}, beta_t)
    a, b = sch.alphas[5], sch.betas[5]
    prec = 1 / (1 - ab_prev) + a / b
    mean = (ab_prev.sqrt() * 0.7 / (1 - ab_prev) + a.sqrt() * -0.3 / b) / prec
    torch.testing.assert_close(1 / prec, var)
    assert abs(out.mean().item() - mean.item()) < 3e-3 and abs(out.var().item() - var.item()) < 3e-3


def test_step_embedding():
    e = sinusoidal_embedding(torch.tensor([0, 1, 19]), 8)
    assert e.shape == (3, 8)
    torch.testing.assert_close(e[0], torch.tensor([0.0] * 4 + [1.0] * 4))
    assert sinusoidal_embedding(torch.tensor([2]), 7).shape == (1, 7)


@pytest.mark.parametrize("name", NAMES)
def test_policies_with_a_diffusion_head(name, tiny_text, tmp_path):
    policy = tiny(name, tiny_text, head="diffusion", diffusion_steps=5, diffusion_hidden=32, diffusion_time_dim=8,
                  **NO_AUG)
    set_random_stats(policy)
    batch = make_batch()
    loss, info = policy.train()(batch)
    assert torch.isfinite(loss)
    loss.backward()
    assert not [n for n, p in policy.named_parameters() if p.requires_grad and p.grad is None]
    policy.eval()
    torch.manual_seed(3)
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (4, 4, 4) and torch.isfinite(chunk).all()
    torch.manual_seed(4)
    assert not torch.equal(chunk, policy.predict_action_chunk(batch))  # a sample, not a point estimate
    policy.save_pretrained(tmp_path / "p")
    loaded = load_policy(tmp_path / "p", tiny_text if name != "base" else None)
    torch.manual_seed(3)
    assert torch.equal(loaded.predict_action_chunk(batch), chunk)
    policy.reset()
    assert policy.select_action({IMG: batch[IMG], keys.OBS_STATE: batch[keys.OBS_STATE],
                                 keys.INSTRUCTION: batch[keys.INSTRUCTION]}).shape == (4, 4)


def test_hypervla_generates_the_diffusion_head(tiny_text):
    policy = tiny("hypervla", tiny_text, head="diffusion", diffusion_steps=5, diffusion_hidden=32,
                  diffusion_time_dim=8)
    names = set(policy.hn.head.specs)
    assert {"head.0.weight", "head.2.bias"} <= names and "head.3.weight" not in names
    assert policy.hn.head.specs["head.0.weight"].shape == (32, 16 + 16 + 8)  # [readout, noisy chunk, step]


def test_diffusion_loss_falls_on_a_tiny_batch(tiny_text):
    """The noise-prediction loss of the monolithic VLA halves within 100 steps on a fixed batch."""
    torch.manual_seed(0)
    policy = tiny("monolithic", tiny_text, head="diffusion", diffusion_steps=5, diffusion_hidden=64,
                  diffusion_time_dim=8, **NO_AUG).train()
    batch = make_batch(B=8, seed=5, instructions=["press the button"] * 4 + ["open the door"] * 4)
    opt = torch.optim.Adam(policy.parameters(), lr=2e-3)
    losses = []
    for _ in range(100):
        loss, info = policy(batch)
        losses.append(info["loss"])
        opt.zero_grad()
        loss.backward()
        opt.step()
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < first / 2, f"diffusion loss {first:.3f} -> {last:.3f}"
