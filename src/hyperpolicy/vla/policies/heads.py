"""Action heads: the readout embedding (B, d) -> an action chunk (B, K, A), as target networks.

Both kinds declare ``param_shapes`` and take their tensors in every call, so HyperVLA can generate them
and the monolithic VLA and ``base`` hold them as ``DirectParams``; names start with ``head.``.

- ``mse``: one linear layer d -> K*A, trained with the masked MSE on normalised actions.
- ``diffusion`` (Octo's option; HyperVLA's ablation): a noise-prediction MLP over [readout, noisy chunk,
  step embedding] (``diffusion_hidden`` x 2, SiLU), trained with the DDPM noise MSE at a uniformly drawn
  step; prediction runs ``diffusion_steps`` ancestral steps from Gaussian noise (nn.diffusion).
"""

from __future__ import annotations

import torch
from torch import nn

from hyperpolicy.nn import ParamSpec, TargetMLP
from hyperpolicy.nn.diffusion import DDPMSchedule, sinusoidal_embedding

HEAD_KINDS = ("mse", "diffusion")


def _batched(params: dict[str, torch.Tensor], specs: dict[str, ParamSpec], B: int) -> dict[str, torch.Tensor]:
    """Shared tensors (no leading dim) -> expanded views (B, *shape) for TargetMLP; generated ones as they are."""
    return {k: params[k].expand(B, *s.shape) if params[k].dim() == len(s.shape) else params[k]
            for k, s in specs.items()}


class ActionHead(nn.Module):
    """``loss(z, params, target, valid)`` and ``predict(z, params)`` for a readout z (B, d).

    target: normalised chunk (B, K, A); valid: (B, K) 1 where the step is not padding."""

    def __init__(self, kind: str, d: int, chunk_size: int, action_dim: int, *, diffusion_steps: int = 20,
                 diffusion_hidden: int = 256, diffusion_time_dim: int = 32, diffusion_clip: float = 5.0):
        super().__init__()
        if kind not in HEAD_KINDS:
            raise ValueError(f"action head: unknown kind '{kind}', expected one of {HEAD_KINDS}")
        self.kind, self.K, self.A = kind, chunk_size, action_dim
        out = chunk_size * action_dim
        if kind == "mse":
            self.net = TargetMLP([d, out], prefix="head.")
        else:
            self.time_dim = diffusion_time_dim
            self.net = TargetMLP([d + out + diffusion_time_dim, diffusion_hidden, diffusion_hidden, out],
                                 activation=nn.SiLU, prefix="head.")
            self.schedule = DDPMSchedule(diffusion_steps, clip=diffusion_clip)

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        return self.net.param_shapes

    def _net(self, x: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.net(x, _batched(params, self.param_shapes, x.shape[0]))

    def eps(self, z: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        """Predicted noise (B, K*A) for the noisy flat chunk x_t (B, K*A) at steps t (B,)."""
        return self._net(torch.cat([z, x_t, sinusoidal_embedding(t, self.time_dim).to(z)], -1), params)

    def loss(self, z: torch.Tensor, params: dict[str, torch.Tensor], target: torch.Tensor, valid: torch.Tensor
             ) -> torch.Tensor:
        B = z.shape[0]
        if self.kind == "mse":
            err = ((self._net(z, params).reshape(B, self.K, self.A) - target) ** 2).mean(-1)  # (B, K)
        else:
            t = torch.randint(0, self.schedule.steps, (B,), device=z.device)
            noise = torch.randn_like(target.reshape(B, -1))  # (B, K*A)
            x_t = self.schedule.q_sample(target.reshape(B, -1), t, noise)
            err = ((self.eps(z, x_t, t, params) - noise) ** 2).reshape(B, self.K, self.A).mean(-1)  # (B, K)
        return (err * valid).sum() / valid.sum().clamp_min(1.0)

    def predict(self, z: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        """The normalised chunk (B, K, A): the linear output, or a DDPM sample conditioned on z."""
        B = z.shape[0]
        if self.kind == "mse":
            return self._net(z, params).reshape(B, self.K, self.A)
        x = self.schedule.sample(lambda x_t, t: self.eps(z, x_t, t, params), (B, self.K * self.A), device=z.device)
        return x.reshape(B, self.K, self.A)
