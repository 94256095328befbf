"""PPO maths: GAE with correct time-limit bootstrapping, clipped surrogate, clipped value loss.

Shapes: T rollout steps, N environments, B minibatch.
"""

from __future__ import annotations

import torch


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
                terminated: torch.Tensor, dones: torch.Tensor, gamma: float, lam: float):
    """Generalised advantage estimation.

    rewards, values (T, N): r_t and V(s_t).
    next_values (T, N): V(s_{t+1}) of the state that *followed* step t: the next rollout state, the
        bootstrap state after the last step, or, when the episode was truncated by the time limit at
        t, the true final observation (not the reset state, and not V(s_t): the reference bug).
    terminated (T, N): the episode ended in a terminal state at t (no bootstrap).
    dones (T, N): the episode ended at t for any reason (terminated or truncated): cuts the GAE sum.

    Returns (advantages (T, N), returns (T, N) = advantages + values).
    """
    T = rewards.shape[0]
    not_term = 1.0 - terminated.to(rewards.dtype)
    not_done = 1.0 - dones.to(rewards.dtype)
    deltas = rewards + gamma * next_values * not_term - values  # (T, N)
    adv = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        running = deltas[t] + gamma * lam * not_done[t] * running
        adv[t] = running
    return adv, adv + values


def next_state_values(values: torch.Tensor, final_values: torch.Tensor, dones: torch.Tensor,
                      last_value: torch.Tensor) -> torch.Tensor:
    """V(s_{t+1}) for every step of a rollout, (T, N): the value ``act`` computed at step t+1 (``values[t + 1]``,
    ``last_value`` after the last step) where the episode went on, and ``final_values[t]`` (V of the true final
    observation) where it ended at step t."""
    following = torch.cat([values[1:], last_value[None]])  # (T, N)
    return torch.where(dones, final_values, following)


def policy_loss(logp: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor, clip: float):
    """Clipped surrogate. Returns (loss, clip fraction)."""
    ratio = torch.exp(logp - logp_old)
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
    clipfrac = ((ratio - 1).abs() > clip).float().mean()
    return -surrogate.mean(), clipfrac


def value_loss(v: torch.Tensor, v_old: torch.Tensor, returns: torch.Tensor, clip: float | None):
    """0.5 * max((v - R)^2, (v_clipped - R)^2), v_clipped = v_old + clip(v - v_old, -c, c)."""
    unclipped = (v - returns) ** 2
    if clip is None:
        return 0.5 * unclipped.mean()
    v_clipped = v_old + (v - v_old).clamp(-clip, clip)
    return 0.5 * torch.max(unclipped, (v_clipped - returns) ** 2).mean()


def approx_kl(logp_old: torch.Tensor, logp: torch.Tensor) -> torch.Tensor:
    """The reference's approximate KL: mean(logp_old - logp)."""
    return (logp_old - logp).mean()


def normalize_advantages(adv: torch.Tensor, eps: float = 1e-8,
                         mean_std: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """(adv - mean) / (std + eps) with ``adv``'s own mean and std, or ``mean_std`` (e.g. over all ranks' data)."""
    mean, std = (adv.mean(), adv.std()) if mean_std is None else mean_std
    return (adv - mean) / (std + eps)
