"""LoRA layers (static and per-sample), injection, freezing, the HyperLoRA generator and the PEFT format.

Everything runs on a tiny 2-block pre-LN Transformer built here, with ``blocks.{i}.mlp.fc1/fc2`` Linears
and an action head, on one torch thread.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import pytest
import torch
from torch import nn

from hyperpolicy.nn.hyperlora import LoRAGenerator
from hyperpolicy.nn.lora import (
    MLP_PATTERN,
    LoRALinear,
    freeze_base,
    inject_lora,
    load_static_adapters,
    lora_layers,
    lora_linear,
    parameter_report,
    per_sample_adapters,
    select_linears,
    static_adapters,
)
from hyperpolicy.nn.peft_format import (
    ADAPTER_CONFIG,
    ADAPTER_WEIGHTS,
    export_model_adapters,
    export_peft,
    load_model_adapters,
    load_peft_adapters,
)

D, OBS, ACT = 8, 5, 3
MLP_PATHS = ["blocks.0.mlp.fc1", "blocks.0.mlp.fc2", "blocks.1.mlp.fc1", "blocks.1.mlp.fc2"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class MLP(nn.Module):
    def __init__(self, d: int):
        super().__init__()
        self.fc1 = nn.Linear(d, 2 * d)
        self.fc2 = nn.Linear(2 * d, d)

    def forward(self, x):
        return self.fc2(torch.relu(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, d: int):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, 2, batch_first=True)
        self.mlp = MLP(d)

    def forward(self, x):
        h = self.ln1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.ln2(x))


class Tiny(nn.Module):
    """obs (B, T, OBS) -> actions (B, T, ACT)."""

    def __init__(self):
        super().__init__()
        self.embed = nn.Linear(OBS, D)
        self.blocks = nn.ModuleList(Block(D) for _ in range(2))
        self.ln = nn.LayerNorm(D)
        self.action_head = nn.Linear(D, ACT)

    def forward(self, x):
        x = self.embed(x)
        for b in self.blocks:
            x = b(x)
        return self.action_head(self.ln(x))


def tiny(seed: int = 0) -> Tiny:
    torch.manual_seed(seed)
    return Tiny().eval()


def randomize_adapters(model: nn.Module, seed: int = 1) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in lora_layers(model).values():
            m.lora_A.copy_(torch.randn(m.lora_A.shape, generator=g) * 0.3)
            m.lora_B.copy_(torch.randn(m.lora_B.shape, generator=g) * 0.3)


def random_per_sample(model: nn.Module, n: int, seed: int = 2) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    return {p: (torch.randn(n, m.rank, m.in_features, generator=g) * 0.3,
                torch.randn(n, m.out_features, m.rank, generator=g) * 0.3) for p, m in lora_layers(model).items()}


# ---- the layer and injection


def test_mlp_pattern_selects_the_two_mlp_layers_of_every_block():
    assert select_linears(tiny()) == MLP_PATHS  # not embed, attention out_proj or action_head
    from hyperpolicy.nn.transformer import TransformerEncoder
    enc = TransformerEncoder(D, n_layers=2, n_heads=2, d_ff=16)
    assert select_linears(enc) == ["layers.0.ff.0", "layers.0.ff.2", "layers.1.ff.0", "layers.1.ff.2"]


def test_at_init_the_adapted_model_equals_the_base_exactly():
    base = tiny()
    x = torch.randn(3, 4, OBS)
    want = base(x)
    static = copy.deepcopy(base)
    layers = inject_lora(static, MLP_PATTERN, rank=4, alpha=8)
    assert list(layers) == MLP_PATHS and all(m.lora_A.abs().sum() > 0 for m in layers.values())
    assert torch.equal(static(x), want)
    # per-sample adapters with B = 0 (what the generator gives at step 0)
    gen_model = copy.deepcopy(base)
    inject_lora(gen_model, MLP_PATTERN, rank=4, static=False)
    adapters = {p: (a, torch.zeros_like(b)) for p, (a, b) in random_per_sample(gen_model, 3).items()}
    with per_sample_adapters(gen_model, adapters):
        assert torch.equal(gen_model(x), want)
    # and a nonzero B changes the output, so the comparison can fail
    randomize_adapters(static)
    assert not torch.allclose(static(x), want, atol=1e-4)


@pytest.mark.parametrize("lead", [(), (5,)], ids=["B,in", "B,T,in"])
def test_per_sample_lora_equals_a_loop_of_static_layers(lead):
    torch.manual_seed(3)
    n, rank = 4, 3
    layer = LoRALinear(nn.Linear(6, 7), rank, alpha=6, static=False, path="fc")
    a, b = 0.3 * torch.randn(n, rank, 6), 0.3 * torch.randn(n, 7, rank)
    x = torch.randn(n, *lead, 6)
    layer.set_adapters(a, b)
    y = layer(x)
    assert y.shape == (n, *lead, 7)
    for i in range(n):
        one = LoRALinear(copy.deepcopy(layer.base_layer), rank, alpha=6, path="fc")
        with torch.no_grad():
            one.lora_A.copy_(a[i])
            one.lora_B.copy_(b[i])
        torch.testing.assert_close(y[i], one(x[i]), atol=1e-6, rtol=0)
        torch.testing.assert_close(y[i], lora_linear(x[i], layer.weight, layer.bias, a[i], b[i], 2.0),
                                   atol=1e-6, rtol=0)
    torch.testing.assert_close(y, lora_linear(x, layer.weight, layer.bias, a, b, 2.0), atol=1e-6, rtol=0)


def test_per_sample_model_equals_static_models_one_per_sample():
    base = tiny()
    n = 3
    x = torch.randn(n, 4, OBS)
    model = copy.deepcopy(base)
    inject_lora(model, MLP_PATHS, rank=2, alpha=4, static=False)
    adapters = random_per_sample(model, n)
    with per_sample_adapters(model, adapters):
        y = model(x)
    assert all(m.adapters is None for m in lora_layers(model).values()), "adapters not cleared on exit"
    assert not torch.allclose(y, base(x), atol=1e-4)
    for i in range(n):
        static = copy.deepcopy(base)
        inject_lora(static, MLP_PATHS, rank=2, alpha=4)
        load_static_adapters(static, {p: (a[i], b[i]) for p, (a, b) in adapters.items()})
        torch.testing.assert_close(y[i], static(x[i:i + 1])[0], atol=1e-6, rtol=0)


def test_merge_equals_unmerged_and_unmerge_restores_the_weight():
    model = tiny()
    inject_lora(model, MLP_PATTERN, rank=3, alpha=5)
    randomize_adapters(model)
    x = torch.randn(2, 4, OBS)
    y = model(x)
    before = {p: m.weight.detach().clone() for p, m in lora_layers(model).items()}
    for m in lora_layers(model).values():
        m.merge()
        m.merge()  # idempotent
    assert all(not torch.allclose(m.weight, before[p]) for p, m in lora_layers(model).items())
    torch.testing.assert_close(model(x), y, atol=1e-6, rtol=1e-6)
    for m in lora_layers(model).values():
        m.unmerge()
    for p, m in lora_layers(model).items():
        torch.testing.assert_close(m.weight, before[p], atol=1e-6, rtol=0)
    torch.testing.assert_close(model(x), y, atol=1e-6, rtol=1e-6)


def test_save_and_load_keep_adapters_and_the_merged_state(tmp_path):
    from safetensors.torch import load_file, save_file

    base = tiny()
    x = torch.randn(2, 4, OBS)
    model = copy.deepcopy(base)
    inject_lora(model, MLP_PATTERN, rank=2)
    randomize_adapters(model)
    y = model(x)
    for merged in (False, True):
        if merged:
            for m in lora_layers(model).values():
                m.merge()
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp_path / f"{merged}.safetensors"))
        fresh = copy.deepcopy(base)
        inject_lora(fresh, MLP_PATTERN, rank=2)
        fresh.load_state_dict(load_file(str(tmp_path / f"{merged}.safetensors")))
        assert all(m.merged == merged for m in lora_layers(fresh).values())
        assert torch.equal(fresh(x), model(x))
        torch.testing.assert_close(fresh(x), y, atol=1e-6, rtol=1e-6)
    for m in lora_layers(fresh).values():
        m.unmerge()
    for p, m in lora_layers(fresh).items():
        torch.testing.assert_close(m.weight, base.get_submodule(p).weight, atol=1e-6, rtol=0)


def test_merge_is_refused_while_per_sample_adapters_are_set():
    model = tiny()
    inject_lora(model, MLP_PATHS[:1], rank=2)
    with (per_sample_adapters(model, random_per_sample(model, 2)),
          pytest.raises(RuntimeError, match=re.escape("'blocks.0.mlp.fc1'") + ".*per-sample")):
        lora_layers(model)["blocks.0.mlp.fc1"].merge()
    lora_layers(model)["blocks.0.mlp.fc1"].merge()  # fine once cleared


def test_the_base_gets_no_gradient():
    model = tiny()
    inject_lora(model, MLP_PATTERN, rank=2)
    randomize_adapters(model)
    freeze_base(model, train=("action_head",))
    model(torch.randn(2, 4, OBS)).square().sum().backward()
    lora_ids = {id(t) for m in lora_layers(model).values() for t in (m.lora_A, m.lora_B)}
    head_ids = {id(t) for t in model.action_head.parameters()}
    for name, p in model.named_parameters():
        if id(p) in lora_ids or id(p) in head_ids:
            assert p.requires_grad and p.grad is not None and p.grad.abs().sum() > 0, name
        else:
            assert not p.requires_grad and p.grad is None, name
    rep = parameter_report(model)
    n_lora = sum(2 * (m.in_features + m.out_features) for m in lora_layers(model).values())
    assert rep.adapters == n_lora
    assert rep.trainable == n_lora + D * ACT + ACT
    assert rep.total == sum(p.numel() for p in model.parameters())
    assert rep.by_module == {"blocks": n_lora, "action_head": D * ACT + ACT}
    assert f"{rep.trainable:,} of {rep.total:,}" in str(rep)


def test_per_sample_gradients_reach_the_adapters_not_the_base():
    model = tiny()
    inject_lora(model, MLP_PATTERN, rank=2, static=False)
    freeze_base(model)
    adapters = {p: (a.requires_grad_(), b.requires_grad_()) for p, (a, b) in random_per_sample(model, 2).items()}
    with per_sample_adapters(model, adapters):
        model(torch.randn(2, 4, OBS)).sum().backward()
    assert all(p.grad is None for p in model.parameters())
    assert all(a.grad.abs().sum() > 0 and b.grad.abs().sum() > 0 for a, b in adapters.values())


# ---- bad input


def test_shape_mismatched_adapters_name_the_layer_and_both_shapes():
    model = tiny()
    inject_lora(model, MLP_PATHS, rank=2)
    fc1 = lora_layers(model)["blocks.1.mlp.fc1"]  # in 8, out 16
    msg = "'blocks.1.mlp.fc1': lora_A has shape (3, 2, 9), expected ('B', 2, 8)"
    with pytest.raises(ValueError, match=re.escape(msg)):
        fc1.set_adapters(torch.zeros(3, 2, 9), torch.zeros(3, 16, 2))
    msg = "'blocks.1.mlp.fc1': lora_B has shape (3, 16, 4), expected ('B', 16, 2)"
    with (pytest.raises(ValueError, match=re.escape(msg)),
          per_sample_adapters(model, {"blocks.1.mlp.fc1": (torch.zeros(3, 2, 8), torch.zeros(3, 16, 4))})):
        pass
    assert fc1.adapters is None
    with pytest.raises(ValueError, match=re.escape("'blocks.0.mlp.fc2': lora_A has shape (2, 8), expected (2, 16)")):
        load_static_adapters(model, {"blocks.0.mlp.fc2": (torch.zeros(2, 8), torch.zeros(8, 2))})
    with pytest.raises(ValueError, match="batch sizes"):
        fc1.set_adapters(torch.zeros(3, 2, 8), torch.zeros(2, 16, 2))
    fc1.set_adapters(torch.zeros(3, 2, 8), torch.zeros(3, 16, 2))
    with pytest.raises(ValueError, match=re.escape("'blocks.1.mlp.fc1': input (2, 8)")):
        fc1(torch.zeros(2, 8))
    with (pytest.raises(ValueError, match=re.escape("['blocks.9.mlp.fc1']: not LoRA layers")),
          per_sample_adapters(model, {"blocks.9.mlp.fc1": (torch.zeros(3, 2, 8), torch.zeros(3, 16, 2))})):
        pass


def test_bad_targets_and_ranks_are_clear_errors_and_leave_the_model_unchanged():
    model = tiny()
    with pytest.raises(ValueError, match=re.escape("LoRA target 'blocks.2.mlp.fc1': no such module")):
        inject_lora(model, ["blocks.0.mlp.fc1", "blocks.2.mlp.fc1"], rank=2)
    assert not lora_layers(model), "a failed injection changed the model"
    with pytest.raises(ValueError, match=re.escape("LoRA target 'blocks.0.ln1': expected an nn.Linear, got LayerNorm")):
        inject_lora(model, ["blocks.0.ln1"], rank=2)
    with pytest.raises(ValueError, match="pattern 'decoder.*' matches no nn.Linear"):
        inject_lora(model, "decoder.*", rank=2)
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match=re.escape(f"rank must be a positive integer, got {bad!r}")):
            inject_lora(model, MLP_PATHS, rank=bad)
    with pytest.raises(ValueError, match="rank must be a positive integer"):
        LoRAGenerator({"fc": (4, 4)}, rank=0, embed_dim=8)
    inject_lora(model, MLP_PATHS[:1], rank=2)
    with pytest.raises(ValueError, match="already a LoRA layer"):
        inject_lora(model, MLP_PATHS[:1], rank=2)
    with pytest.raises(ValueError, match="already a LoRA layer"):
        inject_lora(model, ["blocks.0.mlp.fc1.base_layer"], rank=2)
    assert select_linears(model, r".*fc1.*") == ["blocks.1.mlp.fc1"]  # not the wrapped base layer
    with pytest.raises(ValueError, match="trainable module 'head' does not exist"):
        freeze_base(model, train=("head",))


# ---- the HyperLoRA generator


def test_generator_b_is_exactly_zero_at_init_and_shapes_follow_the_layers():
    model = tiny()
    inject_lora(model, MLP_PATTERN, rank=4, static=False)
    gen = LoRAGenerator.for_model(model, embed_dim=16)
    assert len(gen.heads) == 2, "fc1 and fc2 shapes share one HyperHead each across blocks"
    assert gen.num_generated == 4 * 4 * (D + 2 * D)
    tokens = torch.randn(3, 4, 16)
    out = gen(tokens)
    assert list(out) == MLP_PATHS
    for p, (a, b) in out.items():
        m = lora_layers(model)[p]
        assert a.shape == (3, 4, m.in_features) and b.shape == (3, m.out_features, 4), p
        assert torch.equal(b, torch.zeros_like(b)), p
        assert a.abs().max() <= 1 / m.in_features ** 0.5 and a.std() > 0, p  # PEFT's A init bound
    x = torch.randn(3, 2, OBS)
    with per_sample_adapters(model, out):
        assert torch.equal(model(x), tiny()(x))
    with pytest.raises(ValueError, match=re.escape("expected tokens (B, 4, 16), got (3, 3, 16)")):
        gen(tokens[:, :3])


def test_generator_gradients_reach_the_heads():
    model = tiny()
    inject_lora(model, MLP_PATTERN, rank=2, static=False)
    freeze_base(model)
    gen = LoRAGenerator.for_model(model, embed_dim=16)
    tokens = torch.randn(2, 4, 16)
    x = torch.randn(2, 3, OBS)
    with per_sample_adapters(model, gen(tokens)):
        model(x).square().sum().backward()
    for head in gen.heads:  # at B = 0 the B heads learn at once; the A heads' gradient is exactly 0
        assert head.heads["B"].weight.grad.abs().sum() > 0 and head.heads["B"].bias.grad.abs().sum() > 0
        assert torch.equal(head.heads["A"].weight.grad, torch.zeros_like(head.heads["A"].weight))
    with torch.no_grad():
        for head in gen.heads:
            head.heads["B"].bias.normal_(0, 0.1)
    gen.zero_grad()
    with per_sample_adapters(model, gen(tokens)):
        model(x).square().sum().backward()
    for head in gen.heads:
        assert head.heads["A"].weight.grad.abs().sum() > 0 and head.heads["A"].bias.grad.abs().sum() > 0
    assert all(p.grad is None for p in model.parameters())


# ---- PEFT format


def test_peft_round_trip_static_adapters_and_action_head(tmp_path):
    peft = pytest.importorskip("peft")
    base = tiny()
    model = copy.deepcopy(base)
    inject_lora(model, MLP_PATTERN, rank=3, alpha=6)
    randomize_adapters(model)
    with torch.no_grad():
        model.action_head.weight.add_(0.5)  # trained in full
    x = torch.randn(2, 4, OBS)
    ours = model(x)
    out = export_model_adapters(model, tmp_path / "adapter", modules_to_save=("action_head",),
                                base_model_name_or_path="tiny")
    cfg = json.loads((out / ADAPTER_CONFIG).read_text())
    assert (cfg["peft_type"], cfg["r"], cfg["lora_alpha"], cfg["target_modules"]) == ("LORA", 3, 6.0, MLP_PATHS)
    loaded = load_peft_adapters(out)
    assert set(loaded.adapters) == set(MLP_PATHS) and loaded.adapters["blocks.0.mlp.fc1"][0].shape == (3, D)
    assert loaded.adapters["blocks.0.mlp.fc1"][1].shape == (2 * D, 3)
    pm = peft.PeftModel.from_pretrained(copy.deepcopy(base), str(out)).eval()
    with torch.no_grad():
        theirs = pm(x)
    assert not torch.allclose(theirs, base(x), atol=1e-3)
    torch.testing.assert_close(theirs, ours, atol=1e-5, rtol=0)
    # and back into our own layers
    again = copy.deepcopy(base)
    inject_lora(again, MLP_PATTERN, rank=3, alpha=6)
    load_model_adapters(again, out)
    torch.testing.assert_close(again(x), ours, atol=1e-6, rtol=0)
    assert all(torch.equal(a, static_adapters(again)[p][0]) for p, (a, _) in static_adapters(model).items())


def test_peft_round_trip_of_one_tasks_generated_adapters(tmp_path):
    peft = pytest.importorskip("peft")
    base = tiny()
    model = copy.deepcopy(base)
    inject_lora(model, MLP_PATTERN, rank=2, alpha=4, static=False)
    gen = LoRAGenerator.for_model(model, embed_dim=16)
    with torch.no_grad():
        for head in gen.heads:
            head.heads["B"].weight.normal_(0, 0.2)
    tokens = torch.randn(3, 4, 16)  # 3 tasks
    x = torch.randn(3, 4, OBS)
    adapters = gen(tokens)
    with torch.no_grad(), per_sample_adapters(model, adapters):
        ours = model(x)
    task = 1
    out = export_model_adapters(model, tmp_path / "task1", {p: (a[task:task + 1], b[task:task + 1])
                                                            for p, (a, b) in adapters.items()})
    pm = peft.PeftModel.from_pretrained(copy.deepcopy(base), str(out)).eval()
    with torch.no_grad():
        theirs = pm(x[task:task + 1])[0]
    assert not torch.allclose(theirs, base(x[task:task + 1])[0], atol=1e-3)
    torch.testing.assert_close(theirs, ours[task], atol=1e-5, rtol=0)


def test_truncated_adapter_weights_name_the_file(tmp_path):
    model = tiny()
    inject_lora(model, MLP_PATTERN, rank=2)
    out = export_model_adapters(model, tmp_path / "a")
    w = out / ADAPTER_WEIGHTS
    w.write_bytes(w.read_bytes()[:-40])
    with pytest.raises(ValueError, match=re.escape(str(w)) + ": cannot read adapter weights"):
        load_peft_adapters(out)
    (out / ADAPTER_CONFIG).write_text('{"peft_type": "LORA", "r": 2')
    with pytest.raises(ValueError, match=re.escape(str(out / ADAPTER_CONFIG)) + ": unreadable"):
        load_peft_adapters(out)
    (out / ADAPTER_CONFIG).unlink()
    with pytest.raises(ValueError, match=re.escape(str(out / ADAPTER_CONFIG)) + ": missing"):
        load_peft_adapters(out)


def test_loading_adapters_of_another_shape_names_the_layer(tmp_path):
    small = tiny()
    inject_lora(small, MLP_PATTERN, rank=2)
    out = export_model_adapters(small, tmp_path / "a")
    other = tiny()
    inject_lora(other, MLP_PATTERN, rank=3)
    with pytest.raises(ValueError, match="r 2 / lora_alpha 2 do not match LoRA layer 'blocks.0.mlp.fc1'"):
        load_model_adapters(other, out)


def test_a_failed_export_leaves_no_folder(tmp_path, monkeypatch):
    import hyperpolicy.nn.peft_format as pf

    good = {"fc": (torch.randn(2, 4), torch.randn(5, 2))}
    with pytest.raises(ValueError, match="'fc': lora_B holds NaN"):
        export_peft(tmp_path / "nan", {"fc": (good["fc"][0], torch.full((5, 2), float("nan")))}, 2, 2.0)
    with pytest.raises(ValueError, match=re.escape("'fc': lora_A (2, 4) and lora_B (5, 3)")):
        export_peft(tmp_path / "shape", {"fc": (good["fc"][0], torch.zeros(5, 3))}, 2, 2.0)

    def dies_half_way(tensors, path, metadata=None):
        Path(path).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(pf, "save_file", dies_half_way)
    with pytest.raises(OSError, match="disk full"):
        export_peft(tmp_path / "half", good, 2, 2.0)
    assert list(tmp_path.iterdir()) == [], f"left behind: {list(tmp_path.iterdir())}"
    monkeypatch.undo()
    export_peft(tmp_path / "ok", good, 2, 2.0)
    with pytest.raises(ValueError, match="already exists"):
        export_peft(tmp_path / "ok", good, 2, 2.0)
