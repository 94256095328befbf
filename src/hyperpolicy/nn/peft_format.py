"""LoRA adapters in PEFT's folder format, written and read without PEFT.

A folder holds ``adapter_config.json`` (the fields of ``peft.LoraConfig``: ``peft_type`` "LORA", ``r``,
``lora_alpha``, ``target_modules``, ...) and ``adapter_model.safetensors`` with, per target layer,
``base_model.model.<path>.lora_A.weight`` (R, in) and ``base_model.model.<path>.lora_B.weight`` (out, R),
plus ``base_model.model.<path>.<param>`` for every module trained in full (``modules_to_save``, e.g. an
action head). ``peft.PeftModel.from_pretrained(base_model, folder)`` loads it; so does
:func:`load_peft_adapters`. HyperLoRA exports the adapters it generates for one instruction this way
(one task's ``A_b, B_b`` become static adapters).

The folder is built under a temporary name and renamed when complete (``utils.io.atomic_dir``): a
failed export leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from hyperpolicy.nn.lora import check_adapter_shapes, check_rank, load_static_adapters, lora_layers, static_adapters
from hyperpolicy.utils.io import atomic_dir

ADAPTER_CONFIG = "adapter_config.json"
ADAPTER_WEIGHTS = "adapter_model.safetensors"
PREFIX = "base_model.model."


def peft_lora_config(target_modules: list[str], rank: int, alpha: float, *, modules_to_save: list[str] | None = None,
                     base_model_name_or_path: str | None = None) -> dict[str, Any]:
    """``adapter_config.json`` for plain LoRA (no dropout, no bias, no DoRA/rsLoRA), in ``peft.LoraConfig``'s
    field names; ``target_modules`` are full module paths (PEFT matches a path exactly or by suffix)."""
    return {
        "peft_type": "LORA",
        "task_type": None,
        "base_model_name_or_path": base_model_name_or_path,
        "revision": None,
        "inference_mode": True,
        "r": rank,
        "lora_alpha": alpha,
        "lora_dropout": 0.0,
        "target_modules": list(target_modules),
        "bias": "none",
        "fan_in_fan_out": False,
        "use_rslora": False,
        "use_dora": False,
        "init_lora_weights": True,
        "modules_to_save": list(modules_to_save) if modules_to_save else None,
        "rank_pattern": {},
        "alpha_pattern": {},
        "layers_to_transform": None,
        "layers_pattern": None,
    }


def export_peft(out_dir: str | os.PathLike, adapters: Mapping[str, tuple[torch.Tensor, torch.Tensor]], rank: int,
                alpha: float, *, modules_to_save: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
                base_model_name_or_path: str | None = None) -> Path:
    """Write ``adapters`` (path -> (A (R, in), B (out, R))) and the full weights of ``modules_to_save``
    (path -> that module's state dict) as a PEFT LoRA folder ``out_dir``, which must not exist yet.

    Every tensor is checked first (2-D, rank R, matching A/B widths, finite), ``ValueError`` naming the layer."""
    out = Path(out_dir)
    check_rank(rank, "export_peft")
    if not math.isfinite(float(alpha)):
        raise ValueError(f"export_peft: lora_alpha must be finite, got {alpha!r}")
    if out.exists():
        raise ValueError(f"{out}: already exists; choose a new folder for the adapters")
    if not adapters:
        raise ValueError("export_peft: no adapters to export")
    tensors: dict[str, torch.Tensor] = {}
    for p, (a, b) in adapters.items():
        if a.dim() != 2 or b.dim() != 2 or a.shape[0] != rank or b.shape[1] != rank:
            raise ValueError(f"LoRA layer '{p}': lora_A {tuple(a.shape)} and lora_B {tuple(b.shape)} are not "
                             f"(R, in) and (out, R) with R = {rank}")
        for name, t in (("lora_A", a), ("lora_B", b)):
            if not torch.isfinite(t).all():
                raise ValueError(f"LoRA layer '{p}': {name} holds NaN or Inf; refusing to export")
            tensors[f"{PREFIX}{p}.{name}.weight"] = t.detach().to("cpu", torch.float32).contiguous()
    for p, state in (modules_to_save or {}).items():
        if p in adapters:
            raise ValueError(f"module '{p}': both a LoRA target and a module to save in full")
        for k, t in state.items():
            if not torch.isfinite(t).all():
                raise ValueError(f"module '{p}': {k} holds NaN or Inf; refusing to export")
            tensors[f"{PREFIX}{p}.{k}"] = t.detach().to("cpu").contiguous()
    config = peft_lora_config(list(adapters), rank, float(alpha), modules_to_save=list(modules_to_save or {}),
                              base_model_name_or_path=base_model_name_or_path)
    with atomic_dir(out) as tmp:
        save_file(tensors, str(tmp / ADAPTER_WEIGHTS), metadata={"format": "pt"})
        (tmp / ADAPTER_CONFIG).write_text(json.dumps(config, indent=2) + "\n")
    return out


@dataclass
class PeftAdapters:
    """A PEFT LoRA folder read back: its config, path -> (A (R, in), B (out, R)), and the full weights of
    its ``modules_to_save`` (path -> state dict)."""

    config: dict[str, Any]
    adapters: dict[str, tuple[torch.Tensor, torch.Tensor]]
    modules_to_save: dict[str, dict[str, torch.Tensor]] = field(default_factory=dict)

    @property
    def rank(self) -> int:
        return int(self.config["r"])

    @property
    def alpha(self) -> float:
        return float(self.config["lora_alpha"])


def load_peft_adapters(folder: str | os.PathLike) -> PeftAdapters:
    """Read a PEFT LoRA folder; ``ValueError`` naming the file (and field or key) when it is missing,
    truncated or not plain LoRA of one rank."""
    folder = Path(folder)
    cfg_path, w_path = folder / ADAPTER_CONFIG, folder / ADAPTER_WEIGHTS
    for f in (cfg_path, w_path):
        if not f.is_file():
            raise ValueError(f"{f}: missing (not a PEFT adapter folder)")
    try:
        config = json.loads(cfg_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{cfg_path}: unreadable adapter config ({e})") from e
    if not isinstance(config, dict):
        raise ValueError(f"{cfg_path}: expected a JSON object")
    if config.get("peft_type") != "LORA":
        raise ValueError(f"{cfg_path}: peft_type is {config.get('peft_type')!r}, expected 'LORA'")
    for k in ("r", "lora_alpha"):
        if not isinstance(config.get(k), int | float) or isinstance(config.get(k), bool):
            raise ValueError(f"{cfg_path}: field '{k}' missing or not a number")
    if config.get("rank_pattern") or config.get("alpha_pattern") or config.get("use_rslora") or config.get("use_dora"):
        raise ValueError(f"{cfg_path}: rank_pattern / alpha_pattern / use_rslora / use_dora are not supported "
                         f"(one rank and scale alpha / r for every layer)")
    try:
        tensors = load_file(str(w_path))
    except Exception as e:  # safetensors raises its own error types for truncated or corrupt files
        raise ValueError(f"{w_path}: cannot read adapter weights (truncated or corrupt?): {e}") from e
    a_keys: dict[str, torch.Tensor] = {}
    b_keys: dict[str, torch.Tensor] = {}
    full: dict[str, dict[str, torch.Tensor]] = {}
    saved = list(config.get("modules_to_save") or [])
    for k, t in tensors.items():
        if not k.startswith(PREFIX):
            raise ValueError(f"{w_path}: key '{k}' does not start with '{PREFIX}'")
        rest = k[len(PREFIX):]
        if rest.endswith(".lora_A.weight"):
            a_keys[rest[: -len(".lora_A.weight")]] = t
        elif rest.endswith(".lora_B.weight"):
            b_keys[rest[: -len(".lora_B.weight")]] = t
        else:
            owner = next((m for m in saved if rest.startswith(m + ".")), None)
            if owner is None:
                raise ValueError(f"{w_path}: key '{k}' is neither a LoRA weight nor in modules_to_save {saved}")
            full.setdefault(owner, {})[rest[len(owner) + 1:]] = t
    if set(a_keys) != set(b_keys):
        raise ValueError(f"{w_path}: layers with only one of lora_A / lora_B: {sorted(set(a_keys) ^ set(b_keys))}")
    r = int(config["r"])
    adapters = {}
    for p in a_keys:
        a, b = a_keys[p], b_keys[p]
        if a.dim() != 2 or b.dim() != 2 or a.shape[0] != r or b.shape[1] != r:
            raise ValueError(f"{w_path}: layer '{p}': lora_A {tuple(a.shape)} and lora_B {tuple(b.shape)} are not "
                             f"(r, in) and (out, r) with r = {r} ({cfg_path.name})")
        adapters[p] = (a, b)
    return PeftAdapters(config=config, adapters=adapters, modules_to_save=full)


def export_model_adapters(model: torch.nn.Module, out_dir: str | os.PathLike,
                          adapters: Mapping[str, tuple[torch.Tensor, torch.Tensor]] | None = None, *,
                          modules_to_save: tuple[str, ...] = (), base_model_name_or_path: str | None = None) -> Path:
    """Export the LoRA layers of ``model`` as a PEFT folder: their static adapters, or ``adapters`` (path ->
    (A, B), unbatched or with a batch of 1: one task's generated adapters), at the layers' rank and alpha,
    with the full weights of the modules named in ``modules_to_save`` (e.g. a trained action head)."""
    layers = lora_layers(model)
    if not layers:
        raise ValueError(f"export: {type(model).__name__} has no LoRA layers")
    if adapters is None:
        adapters = static_adapters(model)
    chosen = {}
    for p, (a, b) in adapters.items():
        if p not in layers:
            raise ValueError(f"export: '{p}' is not a LoRA layer of the model; its LoRA layers are {sorted(layers)}")
        if a.dim() == 3 and b.dim() == 3 and a.shape[0] == 1 and b.shape[0] == 1:
            a, b = a[0], b[0]
        m = layers[p]
        check_adapter_shapes(p, m.in_features, m.out_features, m.rank, a, b, batched=False)
        chosen[p] = (a, b)
    settings = {(layers[p].rank, layers[p].alpha) for p in chosen}
    if len(settings) != 1:
        raise ValueError(f"export: the LoRA layers have different (rank, alpha) {sorted(settings)}; PEFT's "
                         f"format needs one (rank_pattern is not written)")
    rank, alpha = settings.pop()
    modules = dict(model.named_modules())
    for t in modules_to_save:
        if not t or t not in modules:
            raise ValueError(f"export: module to save '{t}' does not exist in {type(model).__name__}")
    full = {t: modules[t].state_dict() for t in modules_to_save}
    return export_peft(out_dir, chosen, rank, alpha, modules_to_save=full,
                       base_model_name_or_path=base_model_name_or_path)


def load_model_adapters(model: torch.nn.Module, folder: str | os.PathLike) -> PeftAdapters:
    """Load a PEFT LoRA folder into ``model``'s static LoRA layers (same rank and alpha) and its
    ``modules_to_save``; every layer, shape and key is checked before anything is copied."""
    peft = load_peft_adapters(folder)
    layers = lora_layers(model)
    for p in peft.adapters:
        if p in layers and (layers[p].rank, layers[p].alpha) != (peft.rank, peft.alpha):
            raise ValueError(f"{Path(folder) / ADAPTER_CONFIG}: r {peft.rank} / lora_alpha {peft.alpha:g} do not "
                             f"match LoRA layer '{p}' (rank {layers[p].rank}, alpha {layers[p].alpha:g})")
    modules = dict(model.named_modules())
    for t, state in peft.modules_to_save.items():
        if t not in modules:
            raise ValueError(f"{Path(folder) / ADAPTER_WEIGHTS}: module to save '{t}' does not exist in "
                             f"{type(model).__name__}")
        own = modules[t].state_dict()
        if set(state) != set(own) or any(state[k].shape != own[k].shape for k in own):
            raise ValueError(f"{Path(folder) / ADAPTER_WEIGHTS}: weights of module '{t}' "
                             f"{ {k: tuple(v.shape) for k, v in state.items()} } do not match the model's "
                             f"{ {k: tuple(v.shape) for k, v in own.items()} }")
    load_static_adapters(model, peft.adapters)
    for t, state in peft.modules_to_save.items():
        modules[t].load_state_dict(state)
    return peft
