"""DDPM maths for diffusion action heads (Octo's diffusion head; HyperVLA's diffusion-head ablation).

``DDPMSchedule`` holds a cosine noise schedule (Nichol & Dhariwal 2021) over ``steps`` steps (Octo: 20),
with ``alpha_bar[t] = prod_{s <= t} (1 - beta[s])`` for t in [0, steps):

- ``q_sample(x0, t, noise)``: x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise;
- ``step(x_t, t, eps)``: one ancestral DDPM step x_t -> x_{t-1} through the predicted x0 (clipped to
  +-``clip``), with the posterior mean and variance of q(x_{t-1} | x_t, x0); at t = 0 it returns x0;
- ``sample(eps_fn, shape)``: x_{steps-1} ~ N(0, I), then ``steps`` such steps.

With the exact noise (an oracle eps) every step's x0 is exact, so ``sample`` returns x0 (tested).
``sinusoidal_embedding`` embeds the integer step for the noise-prediction network.
"""

from __future__ import annotations

import math

import torch


def sinusoidal_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """t (B,) integer steps -> (B, dim) [sin, cos] features at geometric frequencies (Transformer style)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half, 1))
    args = t.float()[:, None] * freqs[None]  # (B, half)
    emb = torch.cat([args.sin(), args.cos()], dim=-1)  # (B, 2 * half)
    return emb if dim % 2 == 0 else torch.cat([emb, emb.new_zeros(emb.shape[0], 1)], dim=-1)


class DDPMSchedule:
    """Cosine-schedule DDPM over ``steps`` steps; tensors are float64 on the CPU, cast at use."""

    def __init__(self, steps: int = 20, clip: float | None = 5.0, s: float = 0.008):
        if steps < 1:
            raise ValueError(f"DDPMSchedule: steps must be >= 1, got {steps}")
        self.steps, self.clip = steps, clip
        grid = torch.arange(steps + 1, dtype=torch.float64) / steps
        f = torch.cos((grid + s) / (1 + s) * math.pi / 2) ** 2
        alpha_bar = f[1:] / f[0]  # (steps,)
        prev = torch.cat([torch.ones(1, dtype=torch.float64), alpha_bar[:-1]])
        self.betas = (1 - alpha_bar / prev).clamp(max=0.999)  # (steps,)
        self.alphas = 1 - self.betas
        self.alpha_bar = torch.cumprod(self.alphas, 0)  # (steps,)
        self.alpha_bar_prev = torch.cat([torch.ones(1, dtype=torch.float64), self.alpha_bar[:-1]])

    @staticmethod
    def _at(values: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """values[t] shaped (B, 1, ..., 1) to broadcast against ``like`` (B, ...)."""
        v = values[t.cpu()].to(device=like.device, dtype=like.dtype)
        return v.reshape(-1, *([1] * (like.dim() - 1)))

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x0 (B, ...), t (B,) in [0, steps), noise like x0 -> x_t."""
        ab = self._at(self.alpha_bar, t, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        ab = self._at(self.alpha_bar, t, x_t)
        x0 = (x_t - (1 - ab).sqrt() * eps) / ab.sqrt()
        return x0 if self.clip is None else x0.clamp(-self.clip, self.clip)

    def step(self, x_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor, noise: torch.Tensor | None = None
             ) -> torch.Tensor:
        """One reverse step x_t -> x_{t-1} (all samples at the same or different t; t = 0 gives x0)."""
        x0 = self.predict_x0(x_t, t, eps)
        ab, ab_prev = self._at(self.alpha_bar, t, x_t), self._at(self.alpha_bar_prev, t, x_t)
        beta, alpha = self._at(self.betas, t, x_t), self._at(self.alphas, t, x_t)
        mean = (ab_prev.sqrt() * beta / (1 - ab)) * x0 + (alpha.sqrt() * (1 - ab_prev) / (1 - ab)) * x_t
        var = beta * (1 - ab_prev) / (1 - ab)
        if noise is None:
            noise = torch.randn_like(x_t)
        return mean + var.sqrt() * noise  # var is 0 at t = 0

    def sample(self, eps_fn, shape: tuple[int, ...], device: torch.device | str | None = None,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Draw x0 of ``shape`` (B, ...): ``eps_fn(x_t, t)`` predicts the noise with t (B,)."""
        x = torch.randn(shape, generator=generator, device=device)
        for step in reversed(range(self.steps)):
            t = torch.full((shape[0],), step, dtype=torch.long, device=x.device)
            noise = torch.randn(shape, generator=generator, device=device) if step > 0 else torch.zeros_like(x)
            x = self.step(x, t, eps_fn(x, t), noise)
        return x
