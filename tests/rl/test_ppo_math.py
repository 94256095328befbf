"""PPO maths against hand computations (SB3-style exact tests)."""

from __future__ import annotations

import math

import torch

from hyperpolicy.rl.losses import approx_kl, compute_gae, next_state_values, policy_loss, value_loss


def test_gae_hand_computed_with_truncation_and_termination():
    g, lam = 0.9, 0.5
    # one env, 4 steps: step 1 truncated (time limit), step 3 terminated
    r = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    v = torch.tensor([[0.5], [0.6], [0.7], [0.8]])
    v_final_trunc = 10.0  # V(true final observation of the truncated episode)
    next_v = torch.tensor([[0.6], [v_final_trunc], [0.8], [99.0]])  # 99 is ignored: terminal
    term = torch.tensor([[0.0], [0.0], [0.0], [1.0]])
    done = torch.tensor([[0.0], [1.0], [0.0], [1.0]])
    adv, ret = compute_gae(r, v, next_v, term, done, g, lam)
    d3 = 4.0 - 0.8
    d2 = 3.0 + g * 0.8 - 0.7
    d1 = 2.0 + g * v_final_trunc - 0.6  # bootstrapped with V(s_{t+1}) at the time limit
    d0 = 1.0 + g * 0.6 - 0.5
    a3, a2 = d3, d2 + g * lam * d3
    a1 = d1  # the episode ended: no carry-over from the next episode
    a0 = d0 + g * lam * a1
    torch.testing.assert_close(adv[:, 0], torch.tensor([a0, a1, a2, a3]))
    torch.testing.assert_close(ret, adv + v)


def test_gae_lambda_one_is_discounted_return_minus_value():
    r = torch.rand(6, 3)
    v = torch.rand(6, 3)
    boot = torch.rand(3)
    next_v = torch.cat([v[1:], boot[None]])
    zeros = torch.zeros(6, 3)
    adv, ret = compute_gae(r, v, next_v, zeros, zeros, 0.97, 1.0)
    for t in range(6):
        G = sum(0.97 ** (k - t) * r[k] for k in range(t, 6)) + 0.97 ** (6 - t) * boot
        torch.testing.assert_close(ret[t], G)


def test_clipped_surrogate_and_clip_fraction():
    logp_old = torch.zeros(4)
    logp = torch.log(torch.tensor([1.5, 0.5, 1.1, 0.9]))
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0])
    loss, clipfrac = policy_loss(logp, logp_old, adv, 0.2)
    expected = -torch.tensor([1.2 * 1.0, 0.5 * 1.0, 1.1 * -1.0, 0.9 * -1.0]).mean()
    torch.testing.assert_close(loss, expected)
    assert clipfrac.item() == 0.5


def test_clipped_value_loss():
    v_old = torch.tensor([0.0, 0.0])
    v = torch.tensor([1.0, 0.1])
    ret = torch.tensor([2.0, -1.0])
    # sample 0: unclipped (1-2)^2=1, clipped (0.2-2)^2=3.24 -> 3.24; sample 1: 1.21 vs 1.21
    torch.testing.assert_close(value_loss(v, v_old, ret, 0.2), 0.5 * torch.tensor([3.24, 1.21]).mean())
    torch.testing.assert_close(value_loss(v, v_old, ret, None), 0.5 * torch.tensor([1.0, 1.21]).mean())


def test_approx_kl_sign():
    assert math.isclose(approx_kl(torch.tensor([0.0, 0.0]), torch.tensor([-0.1, -0.3])).item(), 0.2, rel_tol=1e-6)


def test_next_state_values_reuse_the_next_steps_value_except_where_the_episode_ended():
    values = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])  # (T=3, N=2): V(s_t) from act
    final = torch.tensor([[0.0, 0.0], [30.0, 0.0], [0.0, 60.0]])  # V(final obs), only where an episode ended
    dones = torch.tensor([[False, False], [True, False], [False, True]])
    last = torch.tensor([7.0, 8.0])  # V(s_T)
    expected = torch.tensor([[3.0, 4.0], [30.0, 6.0], [7.0, 60.0]])
    assert torch.equal(next_state_values(values, final, dones, last), expected)
