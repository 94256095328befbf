"""Target layers that run on generated (batched) parameters, and grouping a batch by robot.

A target network (hypnettorch's contract) lists ``param_shapes`` and takes ``forward(x, params)``;
parameters carry a leading batch dimension (one set per robot or task), inputs are ``(N, ..., in)``
with the same leading N. Per-limb targets (``LimbLinear``) have one tensor per limb.

A training batch holds many samples of few robots. ``group_by_robot`` finds the robots of a batch
(identical context and limb mask), so that a hypernetwork generates once per robot, and
``RobotGroups.pad`` / ``unpad`` move the samples into ``(U, C, ...)`` blocks (U robots, C samples
per robot at most) so that a target runs on U parameter sets without one copy per sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from functools import cached_property

import torch
from torch import nn

from hyperpolicy.nn.hyper import ParamSpec
from hyperpolicy.nn.lora import check_adapter_shapes, lora_delta


def batched_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """y = x W^T + b with per-batch W.

    x: (B, ..., in); weight: (B, out, in); bias: (B, out). Returns (B, ..., out).
    """
    B = x.shape[0]
    if weight.shape[0] != B:
        raise ValueError(f"batched_linear: {B} inputs but {weight.shape[0]} weight sets")
    lead = x.shape[1:-1]
    y = torch.bmm(x.reshape(B, -1, x.shape[-1]), weight.transpose(1, 2))  # (B, N, out)
    if bias is not None:
        y = y + bias[:, None, :]
    return y.reshape(B, *lead, weight.shape[1])


class TargetMLP(nn.Module):
    """An MLP whose weights are all generated: ``sizes`` = [in, h1, ..., out].

    ``param_shapes`` names tensors ``{prefix}{i}.weight`` (out, in) and ``{prefix}{i}.bias`` (out,).
    Their init (what Bias-HyperInit draws) is an ``nn.Linear``'s by default, or ``weight_init`` /
    ``bias_init`` (``ParamSpec`` init names). ``last_activation``: activation after the last layer too.
    """

    def __init__(self, sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU, *, last_activation: bool = False,
                 prefix: str = "l", weight_init: str = "kaiming_uniform", bias_init: str = "linear_bias"):
        super().__init__()
        if len(sizes) < 2 or min(sizes) <= 0:
            raise ValueError(f"TargetMLP: sizes must list >= 2 positive widths, got {list(sizes)}")
        self.sizes, self.prefix, self.last_activation = list(sizes), prefix, last_activation
        self.weight_init, self.bias_init = weight_init, bias_init
        self.act = activation()

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        shapes = {}
        for i, (a, b) in enumerate(zip(self.sizes[:-1], self.sizes[1:])):
            shapes[f"{self.prefix}{i}.weight"] = ParamSpec((b, a), self.weight_init)
            shapes[f"{self.prefix}{i}.bias"] = ParamSpec((b,), self.bias_init, fan_in=a)
        return shapes

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        """x (N, ..., in); params {name: (N, *shape)}. Returns (N, ..., out)."""
        n = len(self.sizes) - 1
        for i in range(n):
            x = batched_linear(x, params[f"{self.prefix}{i}.weight"], params[f"{self.prefix}{i}.bias"])
            if i < n - 1 or self.last_activation:
                x = self.act(x)
        return x


class LimbLinear(nn.Module):
    """A linear layer with its own generated weights per limb (ModuMorph's HN embedding and decoder).

    ``param_shapes`` is one limb's: ``weight`` (out, in) and ``bias`` (out,), with an ``nn.Linear``'s
    init; ``forward`` takes them for every limb: weight (N, L, out, in), bias (N, L, out).
    """

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        return {"weight": ParamSpec((self.out_dim, self.in_dim)),
                "bias": ParamSpec((self.out_dim,), "linear_bias", fan_in=self.in_dim)}

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        """x (N, L, in) or (N, C, L, in): N parameter sets, C samples each. Returns (N, [C,] L, out)."""
        w, b = params["weight"], params["bias"]  # (N, L, out, in), (N, L, out)
        if x.dim() == 3:
            return torch.einsum("bli,bloi->blo", x, w) + b
        return torch.einsum("ucli,uloi->uclo", x, w) + b[:, None]


class RobotGroups:
    """The samples of a batch grouped by robot: ``inverse`` (B,) gives each sample's robot in [0, U),
    ``first`` (U,) (when known) one sample of each robot."""

    def __init__(self, inverse: torch.Tensor, num_robots: int, first: torch.Tensor | None = None):
        self.inverse, self.num_robots, self.first = inverse, num_robots, first

    @cached_property
    def _layout(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        B = self.inverse.shape[0]
        counts = torch.bincount(self.inverse, minlength=self.num_robots)  # (U,)
        order = torch.argsort(self.inverse, stable=True)  # samples sorted by robot
        rob = self.inverse[order]
        rank = torch.arange(B) - (torch.cumsum(counts, 0) - counts)[rob]  # position inside its robot's group
        return order, rob, rank, int(counts.max())

    def pad(self, x: torch.Tensor) -> torch.Tensor:
        """Samples (B, ...) -> zero-padded per-robot blocks (U, C, ...)."""
        order, rob, rank, C = self._layout
        out = x.new_zeros(self.num_robots, C, *x.shape[1:])
        out[rob, rank] = x[order]
        return out

    def unpad(self, y: torch.Tensor) -> torch.Tensor:
        """Per-robot blocks (U, C, ...) -> samples (B, ...) in the batch's order."""
        order, rob, rank, _ = self._layout
        out = y.new_empty(self.inverse.shape[0], *y.shape[2:])
        out[order] = y[rob, rank]
        return out


def group_by_robot(context: torch.Tensor, limb_mask: torch.Tensor) -> RobotGroups:
    """Group a batch by robot: samples with identical context (B, L, C) and limb mask (B, L) are one
    robot. Robots are numbered in ``torch.unique``'s (sorted) order; ``first`` is each one's first sample."""
    B = context.shape[0]
    key = torch.cat([context.reshape(B, -1), limb_mask.to(context.dtype)], dim=1)  # (B, L*C + L)
    uniq, inverse = torch.unique(key, dim=0, return_inverse=True)
    first = torch.full((len(uniq),), B, dtype=torch.long)
    first.scatter_reduce_(0, inverse, torch.arange(B), reduce="amin")
    return RobotGroups(inverse, len(uniq), first)


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """A linear layer on shared (weight (out, in)) or per-sample (weight (N, out, in)) parameters."""
    if weight.dim() == 2:
        return torch.nn.functional.linear(x, weight, bias)
    return batched_linear(x, weight, bias)


def _layer_norm(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """LayerNorm over the last dim with shared (D,) or per-sample (N, D) affine parameters; x (N, L, D)."""
    y = torch.nn.functional.layer_norm(x, x.shape[-1:], eps=eps)
    if weight.dim() == 1:
        return y * weight + bias
    return y * weight[:, None, :] + bias[:, None, :]


LINEAR_NAMES = ("qkv", "out", "ff1", "ff2")
"""The linear layers of a ``TargetTransformer`` block: fused q/k/v projection, attention output, the two MLP layers."""


def _pre_ln_blocks(x: torch.Tensor, n_layers: int, n_heads: int, prefix: str, act: nn.Module,
                   norm: Callable[[str, torch.Tensor], torch.Tensor],
                   linear: Callable[[str, torch.Tensor], torch.Tensor],
                   blocked: torch.Tensor | None) -> torch.Tensor:
    """The pre-LN Transformer loop shared by :class:`TargetTransformer` (tensors from a dict) and
    :class:`TransformerModule` (modules): ``norm(name, x)`` / ``linear(name, x)`` apply the layer ``name``
    (``{prefix}layers.{i}.qkv``, ...). x (N, L, D); blocked broadcastable to (N, h, L, L), True = masked."""
    N, L, D = x.shape
    h, dh = n_heads, D // n_heads
    for i in range(n_layers):
        q = f"{prefix}layers.{i}"
        y = norm(f"{q}.ln1", x)
        qkv = linear(f"{q}.qkv", y)  # (N, L, 3D)
        qkv = qkv.view(N, L, 3, h, dh).permute(2, 0, 3, 1, 4)  # (3, N, h, L, dh)
        scores = qkv[0] @ qkv[1].transpose(-1, -2) / math.sqrt(dh)  # (N, h, L, L)
        if blocked is not None:
            scores = scores.masked_fill(blocked, float("-inf"))
        att = (scores.softmax(-1) @ qkv[2]).transpose(1, 2).reshape(N, L, D)  # (N, L, D)
        x = x + linear(f"{q}.out", att)
        y = norm(f"{q}.ln2", x)
        y = act(linear(f"{q}.ff1", y))  # (N, L, F)
        x = x + linear(f"{q}.ff2", y)
    return norm(f"{prefix}ln", x)


def _blocked(key_padding_mask: torch.Tensor | None, attn_mask: torch.Tensor | None) -> torch.Tensor | None:
    blocked = None
    if key_padding_mask is not None:
        blocked = key_padding_mask[:, None, None, :]  # (N, 1, 1, L)
    if attn_mask is not None:
        am = attn_mask[None, None]  # (1, 1, L, L)
        blocked = am if blocked is None else blocked | am
    return blocked


class TargetTransformer(nn.Module):
    """A pre-LN Transformer encoder whose every parameter is given to ``forward`` (HyperVLA's policy head).

    ``n_layers`` x (LN -> multi-head self-attention -> residual, LN -> MLP -> residual) -> final LN, the
    same block as :class:`hyperpolicy.nn.transformer.TransformerEncoder` (GELU or ReLU MLP). ``param_shapes``
    names ``{prefix}layers.{i}.{ln1,qkv,out,ln2,ff1,ff2}.{weight,bias}`` and ``{prefix}ln.{weight,bias}``,
    with an ``nn.Linear``'s init for linear layers and ones/zeros for the norms (what Bias-HyperInit draws).

    ``forward`` takes parameters either per sample (leading N: generated by a hypernetwork) or shared
    (no leading dimension: a directly trained network holding them as ``nn.Parameter``s); both run the
    same code, so a generated head and a directly trained one with the same tensors agree exactly.

    LoRA: ``forward(..., lora={name: (A, B)}, lora_scale=s)`` adds ``s * B (A y)`` to the linear layers named
    (``{prefix}layers.{i}.ff1``, ...; :attr:`linear_shapes`), with static (A (R, in), B (out, R)) or per-sample
    (A (N, R, in), B (N, out, R)) adapters (:func:`hyperpolicy.nn.lora.lora_delta`); without ``lora`` the
    computation is unchanged. :meth:`to_module` gives the same network as ``nn.Linear`` / ``nn.LayerNorm``
    modules (what PEFT can target).
    """

    def __init__(self, d_model: int, n_layers: int, n_heads: int, d_ff: int, *, prefix: str = "",
                 activation: str = "gelu"):
        super().__init__()
        if min(d_model, n_layers, n_heads, d_ff) <= 0:
            raise ValueError(f"TargetTransformer: sizes must be positive, got d_model={d_model}, "
                             f"n_layers={n_layers}, n_heads={n_heads}, d_ff={d_ff}")
        if d_model % n_heads:
            raise ValueError(f"TargetTransformer: d_model {d_model} must be divisible by n_heads {n_heads}")
        if activation not in ("gelu", "relu"):
            raise ValueError(f"TargetTransformer: activation '{activation}' not in gelu/relu")
        self.d_model, self.n_layers, self.n_heads, self.d_ff = d_model, n_layers, n_heads, d_ff
        self.prefix = prefix
        self.activation = activation
        self.act = nn.GELU() if activation == "gelu" else nn.ReLU()

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        d, f, p = self.d_model, self.d_ff, self.prefix
        shapes: dict[str, ParamSpec] = {}

        def norm(name: str) -> None:
            shapes[f"{name}.weight"] = ParamSpec((d,), "ones")
            shapes[f"{name}.bias"] = ParamSpec((d,), "zeros")

        def linear(name: str, out_dim: int, in_dim: int) -> None:
            shapes[f"{name}.weight"] = ParamSpec((out_dim, in_dim))
            shapes[f"{name}.bias"] = ParamSpec((out_dim,), "linear_bias", fan_in=in_dim)

        for i in range(self.n_layers):
            q = f"{p}layers.{i}"
            norm(f"{q}.ln1")
            linear(f"{q}.qkv", 3 * d, d)
            linear(f"{q}.out", d, d)
            norm(f"{q}.ln2")
            linear(f"{q}.ff1", f, d)
            linear(f"{q}.ff2", d, f)
        norm(f"{p}ln")
        return shapes

    @property
    def linear_shapes(self) -> dict[str, tuple[int, int]]:
        """Name -> (in, out) of every linear layer (``{prefix}layers.{i}.{qkv,out,ff1,ff2}``): LoRA targets."""
        shapes = self.param_shapes
        return {name[: -len(".weight")]: (s.shape[1], s.shape[0]) for name, s in shapes.items()
                if name.endswith(".weight") and name.rsplit(".", 2)[-2] in LINEAR_NAMES}

    def check_lora(self, lora: Mapping[str, tuple[torch.Tensor, torch.Tensor]], batch: int | None = None) -> None:
        """``ValueError`` naming the layer unless every adapter names a linear layer and fits its shape
        (static, or per sample with ``batch`` samples when given)."""
        shapes = self.linear_shapes
        for name, (a, b) in lora.items():
            if name not in shapes:
                raise ValueError(f"LoRA target '{name}': not a linear layer of this TargetTransformer; its linear "
                                 f"layers are {list(shapes)[:8]}{' ...' if len(shapes) > 8 else ''}")
            i, o = shapes[name]
            batched = a.dim() == 3
            check_adapter_shapes(name, i, o, a.shape[-2] if a.dim() >= 2 else 0, a, b, batched=batched)
            if batched and batch is not None and a.shape[0] != batch:
                raise ValueError(f"LoRA layer '{name}': adapters for {a.shape[0]} samples, input has {batch}")

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor], key_padding_mask: torch.Tensor | None = None,
                attn_mask: torch.Tensor | None = None, *,
                lora: Mapping[str, tuple[torch.Tensor, torch.Tensor]] | None = None,
                lora_scale: float = 1.0) -> torch.Tensor:
        """x (N, L, D); params {name: (N, *shape)} or {name: shape}; key_padding_mask (N, L) True where padded;
        attn_mask (L, L) True where query i may NOT attend to key j; lora {linear name: (A, B)} static or
        per sample (N leading). Returns (N, L, D)."""
        N, L, D = x.shape
        if self.d_model != D:
            raise ValueError(f"TargetTransformer: expected width {self.d_model}, got {D}")

        def norm(name: str, y: torch.Tensor) -> torch.Tensor:
            return _layer_norm(y, params[f"{name}.weight"], params[f"{name}.bias"])

        adapters = lora or {}
        if adapters:
            self.check_lora(adapters, N)

        def linear(name: str, y: torch.Tensor) -> torch.Tensor:
            out = _linear(y, params[f"{name}.weight"], params[f"{name}.bias"])
            if name in adapters:
                a, b = adapters[name]
                out = out + lora_scale * lora_delta(y, a, b)
            return out

        return _pre_ln_blocks(x, self.n_layers, self.n_heads, self.prefix, self.act, norm, linear,
                              _blocked(key_padding_mask, attn_mask))

    def to_module(self, params: Mapping[str, torch.Tensor]) -> TransformerModule:
        """The same network with shared ``params`` (no leading dimension) copied into ``nn.Linear`` /
        ``nn.LayerNorm`` modules named ``layers.{i}.{ln1,qkv,out,ln2,ff1,ff2}`` and ``ln`` (the prefix
        dropped), e.g. for PEFT. Its outputs equal ``forward(x, params)`` exactly."""
        module = TransformerModule(self.d_model, self.n_layers, self.n_heads, self.d_ff, activation=self.activation)
        with torch.no_grad():
            for name, t in module.state_dict().items():
                src = params[f"{self.prefix}{name}"]
                if src.shape != t.shape:
                    raise ValueError(f"TargetTransformer.to_module: '{self.prefix}{name}' has shape "
                                     f"{tuple(src.shape)}, expected shared {tuple(t.shape)}")
                t.copy_(src)
        return module


class TransformerModule(nn.Module):
    """:class:`TargetTransformer` as modules: ``layers.{i}.{ln1,qkv,out,ln2,ff1,ff2}`` and ``ln``, each an
    ``nn.LayerNorm`` or ``nn.Linear`` holding its own weights (a view PEFT can inject LoRA into).

    The linear layers are called as modules (so a wrapper such as PEFT's LoRA layer takes effect); the norms
    only hold their affine weights and run the same arithmetic as ``TargetTransformer`` (normalise, then
    scale and shift), so both agree bit for bit."""

    def __init__(self, d_model: int, n_layers: int, n_heads: int, d_ff: int, *, activation: str = "gelu"):
        super().__init__()
        d, f = d_model, d_ff
        self.n_layers, self.n_heads = n_layers, n_heads
        self.layers = nn.ModuleList(nn.ModuleDict({
            "ln1": nn.LayerNorm(d), "qkv": nn.Linear(d, 3 * d), "out": nn.Linear(d, d),
            "ln2": nn.LayerNorm(d), "ff1": nn.Linear(d, f), "ff2": nn.Linear(f, d)}) for _ in range(n_layers))
        self.ln = nn.LayerNorm(d)
        self.act = nn.GELU() if activation == "gelu" else nn.ReLU()

    def forward(self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None,
                attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x (N, L, D), masks as :meth:`TargetTransformer.forward`. Returns (N, L, D)."""
        modules = dict(self.named_modules())

        def norm(name: str, y: torch.Tensor) -> torch.Tensor:
            m = modules[name]
            return _layer_norm(y, m.weight, m.bias, m.eps)

        def linear(name: str, y: torch.Tensor) -> torch.Tensor:
            return modules[name](y)

        return _pre_ln_blocks(x, self.n_layers, self.n_heads, "", self.act, norm, linear,
                              _blocked(key_padding_mask, attn_mask))


class DirectParams(nn.Module):
    """Directly trained parameters for a target network's ``param_shapes`` (the "no hypernetwork" case).

    Each tensor is an ``nn.Parameter`` drawn from its ``ParamSpec`` init, i.e. from the same distribution
    that Bias-HyperInit puts into a ``HyperHead``'s biases; ``params()`` returns them under the target's
    names (shared: no leading batch dimension), ready for ``target.forward(x, params)``.
    """

    def __init__(self, param_shapes: dict[str, ParamSpec | tuple[int, ...]], generator: torch.Generator | None = None):
        super().__init__()
        from hyperpolicy.nn.hyper import as_spec

        self.names = list(param_shapes)
        # nn.ParameterDict keys may not contain "."
        self.values = nn.ParameterDict({k.replace(".", "__"): nn.Parameter(as_spec(s).sample(generator))
                                        for k, s in param_shapes.items()})

    def params(self) -> dict[str, torch.Tensor]:
        return {k: self.values[k.replace(".", "__")] for k in self.names}
