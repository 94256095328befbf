"""HyperLoRA, MT-LoRA and ST-LoRA on a tiny frozen monolithic VLA: equality with the base at init, gradients,
per-sample adapters, parameter and memory accounting, checkpoints, the PEFT round trip, bad input, learning,
and ``hyperpolicy lora export``."""

from __future__ import annotations

import json
import re

import pytest
import torch
from safetensors.torch import load_file

from hyperpolicy import keys
from hyperpolicy.cli import main
from hyperpolicy.nn import TargetTransformer
from hyperpolicy.nn.lora import MLP_PATTERN, lora_linear
from hyperpolicy.nn.peft_format import ADAPTER_CONFIG, ADAPTER_WEIGHTS
from hyperpolicy.runs.errors import CheckpointError
from hyperpolicy.vla.policies import POLICIES, load_policy, make_config, make_policy
from hyperpolicy.vla.policies.hyperlora import (
    HyperLoRAConfig,
    LoRAHyperNetwork,
    MTLoRAConfig,
    matched_rank,
)

from .test_policies import NO_AUG, TINY
from .vla_data import overfit, set_random_stats

IMG = keys.image_key("corner")
TASKS = ("press the button", "open the door")
BASE_SIZES = {"image_size": 32, "cnn_channels": (8, 16, 16), "max_text_tokens": 16, "d_model": 16, "layers": 2,
              "heads": 2, "mlp": 32}
LORA = {"hyperlora": {"hn_dim": 16, "hn_layers": 2, "hn_heads": 2, "hn_mlp": 32},
        "mt-lora": {"rank": 4},
        "st-lora": {"tasks": TASKS}}
NAMES = sorted(LORA)
TARGETS = [f"transformer.layers.{i}.{fc}" for i in range(2) for fc in ("ff1", "ff2")]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def base_dir(tiny_text, tmp_path_factory):
    """A tiny pretrained monolithic VLA (2 blocks, d 16) with statistics, saved."""
    torch.manual_seed(0)
    base = make_policy("monolithic", "cpu", text=tiny_text, **BASE_SIZES)
    set_random_stats(base)
    return base.eval().save_pretrained(tmp_path_factory.mktemp("base") / "monolithic")


def adapted(name, tiny_text, base_dir, **overrides):
    torch.manual_seed(0)
    return make_policy(name, "cpu", text=tiny_text, base=str(base_dir), **{**LORA[name], **NO_AUG, **overrides})


def make_batch(B=4, seed=0, instructions=None):
    g = torch.Generator().manual_seed(seed)
    instructions = instructions or [TASKS[i % 2] for i in range(B)]
    return {IMG: torch.rand(B, 3, 32, 32, generator=g), keys.OBS_STATE: torch.randn(B, 4, generator=g),
            keys.ACTION: torch.rand(B, 4, 4, generator=g) * 2 - 1,
            keys.ACTION_IS_PAD: torch.zeros(B, 4, dtype=torch.bool), keys.INSTRUCTION: instructions,
            keys.TASK: instructions}


def perturb(policy, std=0.3):
    """Move the adapters (or the generator's heads) and the action head off their init: nonzero, task-dependent."""
    with torch.no_grad():
        if policy.name == "hyperlora":
            for head in policy.hn.generator.heads:
                for lin in head.heads.values():
                    lin.weight.normal_(0, std)
        else:
            for p in policy.lora_B.values():
                p.normal_(0, std)
        for p in policy.head.parameters():
            p.add_(torch.randn_like(p) * 0.05)


def test_every_registered_policy_is_tested():
    assert set(POLICIES) == set(TINY) | set(LORA)


# ---- the hook in the TargetTransformer ------------------------------------------------------------------------


def reference_forward(tf, x, params, key_padding_mask, attn_mask):
    """TargetTransformer.forward as it was before the LoRA hook (op for op): the hook must not change it."""
    import math

    from hyperpolicy.nn.functional import _layer_norm, _linear

    N, L, D = x.shape
    h, dh = tf.n_heads, D // tf.n_heads
    blocked = key_padding_mask[:, None, None, :] | attn_mask[None, None]
    for i in range(tf.n_layers):
        q = f"layers.{i}"
        y = _layer_norm(x, params[f"{q}.ln1.weight"], params[f"{q}.ln1.bias"])
        qkv = _linear(y, params[f"{q}.qkv.weight"], params[f"{q}.qkv.bias"]).view(N, L, 3, h, dh).permute(2, 0, 3, 1, 4)
        scores = (qkv[0] @ qkv[1].transpose(-1, -2) / math.sqrt(dh)).masked_fill(blocked, float("-inf"))
        att = (scores.softmax(-1) @ qkv[2]).transpose(1, 2).reshape(N, L, D)
        x = x + _linear(att, params[f"{q}.out.weight"], params[f"{q}.out.bias"])
        y = _layer_norm(x, params[f"{q}.ln2.weight"], params[f"{q}.ln2.bias"])
        y = tf.act(_linear(y, params[f"{q}.ff1.weight"], params[f"{q}.ff1.bias"]))
        x = x + _linear(y, params[f"{q}.ff2.weight"], params[f"{q}.ff2.bias"])
    return _layer_norm(x, params["ln.weight"], params["ln.bias"])


def test_target_transformer_lora_and_module_view():
    torch.manual_seed(0)
    tf = TargetTransformer(8, 2, 2, 16)
    params = {k: s.sample() for k, s in tf.param_shapes.items()}
    x, pad = torch.randn(3, 5, 8), torch.tensor([[False] * 5, [False] * 4 + [True], [False] * 3 + [True] * 2])
    mask = torch.rand(5, 5) > 0.7
    mask.fill_diagonal_(False)
    out = tf(x, params, pad, mask)
    assert torch.equal(out, reference_forward(tf, x, params, pad, mask))
    view = tf.to_module(params)
    assert [n for n, m in view.named_modules() if type(m) is torch.nn.Linear][:4] == \
        ["layers.0.qkv", "layers.0.out", "layers.0.ff1", "layers.0.ff2"]
    assert torch.equal(view(x, pad, mask), out)  # the nn.Linear view computes exactly the same
    assert list(tf.linear_shapes)[2:4] == ["layers.0.ff1", "layers.0.ff2"]
    assert tf.linear_shapes["layers.0.ff1"] == (8, 16)
    assert [n for n in tf.linear_shapes if re.fullmatch(MLP_PATTERN, n)] == \
        ["layers.0.ff1", "layers.0.ff2", "layers.1.ff1", "layers.1.ff2"]
    # per-sample adapters = a loop over samples with static ones; B = 0 changes nothing
    lora = {"layers.1.ff1": (torch.randn(3, 2, 8), torch.randn(3, 16, 2)),
            "layers.0.ff2": (torch.randn(3, 2, 16), torch.randn(3, 8, 2))}
    batched = tf(x, params, pad, mask, lora=lora, lora_scale=0.5)
    assert not torch.allclose(batched, out, atol=1e-3)
    for b in range(3):
        one = tf(x[b:b + 1], params, pad[b:b + 1], mask, lora={k: (a[b], bb[b]) for k, (a, bb) in lora.items()},
                 lora_scale=0.5)
        torch.testing.assert_close(one[0], batched[b], atol=1e-6, rtol=1e-5)
    zero = {k: (a, torch.zeros_like(b)) for k, (a, b) in lora.items()}
    assert torch.equal(tf(x, params, pad, mask, lora=zero), out)
    y = torch.randn(3, 5, 8)
    w, bias = params["layers.0.ff1.weight"], params["layers.0.ff1.bias"]
    a, b = torch.randn(2, 8), torch.randn(16, 2)
    torch.testing.assert_close(lora_linear(y, w, bias, a, b, 0.5), y @ w.T + bias + 0.5 * (y @ a.T) @ b.T)


def test_target_transformer_rejects_bad_adapters():
    tf = TargetTransformer(8, 2, 2, 16)
    params = {k: s.sample() for k, s in tf.param_shapes.items()}
    x = torch.randn(3, 5, 8)
    with pytest.raises(ValueError, match=re.escape("LoRA target 'layers.2.ff1': not a linear layer")):
        tf(x, params, lora={"layers.2.ff1": (torch.zeros(2, 8), torch.zeros(16, 2))})
    with pytest.raises(ValueError, match=re.escape("'layers.0.ff1': lora_A has shape (2, 16), expected (2, 8)")):
        tf(x, params, lora={"layers.0.ff1": (torch.zeros(2, 16), torch.zeros(16, 2))})
    with pytest.raises(ValueError, match=re.escape("'layers.0.ff2': lora_B has shape (8, 3), expected (8, 2)")):
        tf(x, params, lora={"layers.0.ff2": (torch.zeros(2, 16), torch.zeros(8, 3))})
    with pytest.raises(ValueError, match="adapters for 2 samples, input has 3"):
        tf(x, params, lora={"layers.0.ff1": (torch.zeros(2, 2, 8), torch.zeros(2, 16, 2))})


# ---- the adapted policies -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_at_init_the_adapted_vla_equals_the_base(name, tiny_text, base_dir):
    base = load_policy(base_dir, tiny_text)
    policy = adapted(name, tiny_text, base_dir).eval()
    assert policy.targets == {p: ((16, 32) if p.endswith("ff1") else (32, 16)) for p in TARGETS}
    assert policy.config.base_sha256 == json.loads((base_dir / "config.json").read_text())["model_sha256"]
    batch = make_batch()
    assert torch.equal(policy.predict_action_chunk(batch), base.predict_action_chunk(batch))
    policy.train()  # in training mode too (its augmentation off; the base stays in eval mode): the base's loss
    assert torch.equal(policy(batch)[0], base(batch)[0]) and not policy.base.training
    perturb(policy)
    assert not torch.allclose(policy.eval().predict_action_chunk(batch), base.eval().predict_action_chunk(batch))


@pytest.mark.parametrize("name", NAMES)
def test_the_base_gets_no_gradient_the_adapters_and_head_do(name, tiny_text, base_dir):
    policy = adapted(name, tiny_text, base_dir).train()
    assert all(not p.requires_grad for p in policy.base.parameters())
    opt = torch.optim.SGD(policy.param_groups(lr=0.05), lr=0.05)
    for step in range(2):
        opt.zero_grad()
        policy(make_batch(seed=step))[0].backward()
        assert all(p.grad is None for p in policy.base.parameters())
        assert all(p.grad.abs().sum() > 0 for p in policy.head.parameters())
        if name == "hyperlora":
            gen = policy.hn.generator
            assert all(h.heads["B"].weight.grad.abs().sum() > 0 for h in gen.heads)
            body = [p.grad for p in policy.hn.encoder.parameters()]
            if step == 0:  # Bias-HyperInit: zero head weights, so the HN body learns from the second step on
                assert all(g is None or g.abs().sum() == 0 for g in body)
            else:
                assert all(g.abs().sum() > 0 for n, g in zip(dict(policy.hn.encoder.named_parameters()), body)
                           if "ff" in n)
                assert policy.hn.layer_tokens.grad.abs().sum() > 0 and policy.hn.text_proj.weight.grad.abs().sum() > 0
        else:
            assert all(p.grad.abs().sum() > 0 for p in policy.lora_B.values())
        opt.step()
    groups = {g["name"] for g in policy.param_groups(lr=1e-3)}
    assert "vision" not in groups  # the base's encoder is frozen
    frozen = adapted(name, tiny_text, base_dir, train_head=False)
    assert all(not p.requires_grad for p in frozen.head.parameters())


def test_generate_gives_zero_b_at_init_and_task_dependent_adapters_after(tiny_text, base_dir):
    policy = adapted("hyperlora", tiny_text, base_dir)
    out = policy.generate(["press the button", "grab the puck"])  # the second was never seen: zero-shot
    assert list(out) == TARGETS
    for p, (a, b) in out.items():
        i, o = policy.targets[p]
        assert a.shape == (2, 4, i) and b.shape == (2, o, 4) and torch.equal(b, torch.zeros_like(b))
    perturb(policy)
    one = policy.generate("grab the puck")
    a, b = one["transformer.layers.0.ff1"]
    assert a.shape[0] == 1 and b.abs().sum() > 0 and not a.requires_grad
    torch.testing.assert_close(b[0], policy.generate(["press the button", "grab the puck"])[
        "transformer.layers.0.ff1"][1][1])
    assert not torch.allclose(b[0], policy.generate("press the button")["transformer.layers.0.ff1"][1][0])
    with pytest.raises(ValueError, match="non-empty instruction"):
        policy.generate("  ")


@pytest.mark.parametrize("name", ["hyperlora", "st-lora"])
def test_a_batch_mixing_two_tasks_equals_each_task_alone(name, tiny_text, base_dir):
    policy = adapted(name, tiny_text, base_dir)
    perturb(policy)
    policy.eval()
    batch = make_batch(B=4, instructions=[TASKS[0], TASKS[1], TASKS[1], TASKS[0]])
    mixed = policy.predict_action_chunk(batch)
    for task in TASKS:
        rows = [i for i, t in enumerate(batch[keys.INSTRUCTION]) if t == task]
        alone = {k: (v[rows] if torch.is_tensor(v) else [v[i] for i in rows]) for k, v in batch.items()}
        torch.testing.assert_close(policy.predict_action_chunk(alone), mixed[rows], atol=1e-6, rtol=1e-5)
    assert not torch.allclose(mixed[0], policy.predict_action_chunk({**batch, keys.INSTRUCTION: [TASKS[1]] * 4,
                                                                     keys.TASK: [TASKS[1]] * 4})[0], atol=1e-4)


def test_select_action_generates_once_per_instruction_and_episode(tiny_text, base_dir):
    policy = adapted("hyperlora", tiny_text, base_dir, n_action_steps=1)
    perturb(policy)
    policy.eval()
    calls = []
    policy.hn.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    policy.reset()
    for t in range(3):
        step = make_batch(B=2, seed=t, instructions=list(TASKS))
        before = len(calls)
        action = policy.select_action(step)
        assert calls[before:] == ([2] if t == 0 else []), "one HN call for both instructions, at the first step only"
        torch.testing.assert_close(action, policy.predict_action_chunk(step)[:, 0], atol=1e-6, rtol=1e-5)
    assert policy.cached_instructions == list(TASKS)
    before = len(calls)
    policy.select_action(make_batch(B=3, instructions=[TASKS[0], "grab the puck", TASKS[1]]))  # a new one joins
    assert calls[before:] == [1] and policy.cached_instructions == [*TASKS, "grab the puck"]
    policy.reset()
    assert policy.cached_instructions == []
    policy.select_action(make_batch(B=1, instructions=["grab the puck"]))
    assert calls[-1] == 1 and policy.cached_instructions == ["grab the puck"]


# ---- accounting ---------------------------------------------------------------------------------------------


def test_mt_lora_rank_matches_hyperloras_trainable_parameters(tiny_text, base_dir):
    hyper = adapted("hyperlora", tiny_text, base_dir)
    report = hyper.parameter_report()
    head = sum(p.numel() for p in hyper.head.parameters())
    assert report.trainable == head + sum(p.numel() for p in hyper.hn.parameters()) and report.adapters == 0
    per_rank = sum(i + o for i, o in hyper.targets.values())
    r = matched_rank(report.trainable - head, hyper.targets)
    mt = adapted("mt-lora", tiny_text, base_dir, rank=r)
    mt_report = mt.parameter_report()
    assert mt_report.adapters == r * per_rank and mt_report.trainable == head + r * per_rank
    assert abs(mt_report.trainable - report.trainable) <= per_rank / 2  # the closest rank
    for other in (r - 1, r + 1):
        assert abs(head + other * per_rank - report.trainable) >= abs(mt_report.trainable - report.trainable)
    assert mt_report.total == report.total - report.trainable + mt_report.trainable
    assert matched_rank(10, {"a": (100, 100)}) == 1
    # at the thesis' sizes (Octo-Small's 12 blocks of 384 / 1536, HyperLoRA's 2 x 128 HN, rank 4) the matched
    # rank is the thesis' 48 give or take the text encoder (MiniLM's 384-d tokens here)
    def matched(preset, blocks, d, mlp):
        shapes = {f"transformer.layers.{i}.{fc}": ((d, mlp) if fc == "ff1" else (mlp, d))
                  for i in range(blocks) for fc in ("ff1", "ff2")}
        c = HyperLoRAConfig.preset(preset)
        hn = LoRAHyperNetwork(384, 32, shapes, c.rank, c.hn_dim, c.hn_layers, c.hn_heads, c.hn_mlp)
        return matched_rank(sum(p.numel() for p in hn.parameters()), shapes)

    assert 44 <= matched("thesis", 12, 384, 1536) <= 52 and MTLoRAConfig.preset("thesis").rank == 48
    assert matched("cpu", 4, 128, 512) == MTLoRAConfig.preset("cpu").rank  # the monolithic cpu preset's sizes


def test_adapter_memory_st_lora_grows_linearly_the_others_stay_constant(tiny_text, base_dir):
    hyper, mt, st = (adapted(n, tiny_text, base_dir) for n in ("hyperlora", "mt-lora", "st-lora"))
    one_task = 4 * sum(4 * (i + o) for i, o in st.targets.values())  # float32, rank 4
    assert [st.adapter_bytes(t) for t in (1, 2, 10, 70)] == [one_task * t for t in (1, 2, 10, 70)]
    assert st.adapter_bytes(2) == sum(p.numel() * 4 for p in st.adapter_parameters())  # what it holds: 2 tasks
    assert mt.adapter_bytes(1) == mt.adapter_bytes(70) == one_task  # rank 4 here
    hn_bytes = sum(p.numel() * 4 for p in hyper.hn.parameters())
    assert hyper.adapter_bytes(1) == hyper.adapter_bytes(70) == hn_bytes
    with pytest.raises(ValueError, match="num_tasks must be a positive integer"):
        st.adapter_bytes(0)


# ---- checkpoints -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_save_and_load_give_identical_actions(name, tiny_text, base_dir, tmp_path):
    policy = adapted(name, tiny_text, base_dir)
    perturb(policy)
    set_random_stats(policy, seed=3)
    policy.eval()
    d = policy.save_pretrained(tmp_path / "p")
    saved = load_file(str(d / "model.safetensors"))
    assert not any(k.startswith(("base.", "vision.")) for k in saved), "the frozen base is not saved"
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["type"] == name and cfg["base"] == str(base_dir.resolve()) and cfg["base_sha256"]
    loaded = load_policy(d, tiny_text)
    assert type(loaded) is type(policy) and loaded.config == policy.config
    batch = make_batch()
    assert torch.equal(policy.predict_action_chunk(batch), loaded.predict_action_chunk(batch))
    # set_stats takes the adaptation data's action statistics; the frozen base keeps its state statistics
    assert torch.equal(loaded.state_mean, loaded.base.state_mean)
    assert not torch.equal(loaded.action_mean, loaded.base.action_mean)


def test_a_missing_or_different_base_folder_is_a_clear_error(tiny_text, base_dir, tmp_path):
    import shutil

    own_base = tmp_path / "base"
    shutil.copytree(base_dir, own_base)
    policy = adapted("mt-lora", tiny_text, own_base)
    d = policy.save_pretrained(tmp_path / "p")
    torch.manual_seed(1)
    other = make_policy("monolithic", "cpu", text=tiny_text, **BASE_SIZES)
    shutil.rmtree(own_base)
    with pytest.raises(CheckpointError, match=f"base VLA folder {re.escape(str(own_base))}: missing"):
        load_policy(d, tiny_text)
    other.save_pretrained(own_base)  # the same architecture, other weights
    with pytest.raises(CheckpointError, match="differ from the base this policy was made from"):
        load_policy(d, tiny_text)
    with pytest.raises(CheckpointError, match="base VLA folder .*nowhere: missing"):
        make_config("hyperlora", "cpu", base=str(tmp_path / "nowhere"))
    hv = make_policy("hypervla", "cpu", text=tiny_text, **TINY["hypervla"]).save_pretrained(tmp_path / "hv")
    with pytest.raises(CheckpointError, match="a 'hypervla' policy; LoRA adapts a 'monolithic' VLA"):
        make_config("mt-lora", "cpu", base=str(hv))
    with pytest.raises(ValueError, match=r"HyperLoRAConfig.base: not set"):
        make_policy("hyperlora", "cpu", text=tiny_text)


# ---- bad input ------------------------------------------------------------------------------------------------


def test_bad_adapters_targets_ranks_and_fields_are_clear_errors(tiny_text, base_dir):
    policy = adapted("mt-lora", tiny_text, base_dir)
    good = policy.task_adapters(TASKS[0])
    with pytest.raises(ValueError, match=re.escape(
            "LoRA layer 'transformer.layers.0.ff1': lora_A has shape (4, 32), expected (4, 16)")):
        policy.check_adapters({**good, "transformer.layers.0.ff1": (torch.zeros(4, 32), torch.zeros(32, 4))})
    with pytest.raises(ValueError, match=re.escape("'transformer.layers.1.ff2': lora_B has shape (4, 16, 2), "
                                                   "expected ('B', 16, 4)")):
        policy.adapted_readout(make_batch(), {**good, "transformer.layers.1.ff2": (torch.zeros(4, 4, 32),
                                                                                   torch.zeros(4, 16, 2))})
    not_target = "LoRA adapters for ['transformer.layers.{}']: not target layers"
    with pytest.raises(ValueError, match=re.escape(not_target.format("7.ff1"))):
        policy.check_adapters({"transformer.layers.7.ff1": good["transformer.layers.0.ff1"]})
    with pytest.raises(ValueError, match=re.escape(not_target.format("0.qkv"))):
        policy.adapted_readout(make_batch(), {"transformer.layers.0.qkv": (torch.zeros(4, 16), torch.zeros(48, 4))})
    with pytest.raises(ValueError, match=re.escape("lora_targets 'transformer\\.layers\\.9\\..*' matches no linear")):
        adapted("hyperlora", tiny_text, base_dir, lora_targets=r"transformer\.layers\.9\..*")
    attn = adapted("mt-lora", tiny_text, base_dir, lora_targets=r"transformer\.layers\.\d+\.(qkv|out)")
    assert list(attn.targets) == [f"transformer.layers.{i}.{n}" for i in range(2) for n in ("qkv", "out")]
    for name in NAMES:
        for bad in (0, -2):
            with pytest.raises(ValueError, match=re.escape(f"rank must be a positive integer, got {bad}")):
                make_config(name, "cpu", base=str(base_dir), rank=bad)
    with pytest.raises(ValueError, match="chunk_size is 8 but the base VLA .* has 4"):
        adapted("hyperlora", tiny_text, base_dir, chunk_size=8)
    with pytest.raises(ValueError, match="unknown config key.*hn_width"):
        make_config("hyperlora", "cpu", base=str(base_dir), hn_width=3)
    st = adapted("st-lora", tiny_text, base_dir)
    with pytest.raises(ValueError, match=re.escape("ST-LoRA: no adapter for task(s) ['grab the puck']")):
        st.predict_action_chunk(make_batch(B=1, instructions=["grab the puck"]))
    with pytest.raises(ValueError, match="STLoRAConfig.tasks: empty"):
        adapted("st-lora", tiny_text, base_dir, tasks=())
    with pytest.raises(ValueError, match="duplicate tasks"):
        make_config("st-lora", "cpu", base=str(base_dir), tasks=("a", "a"))


# ---- PEFT ------------------------------------------------------------------------------------------------------


def test_peft_round_trip_of_one_tasks_generated_adapters(tiny_text, base_dir, tmp_path):
    peft = pytest.importorskip("peft")
    policy = adapted("hyperlora", tiny_text, base_dir).train()
    view = policy.peft_view()
    batch = make_batch(B=2, instructions=[TASKS[1]] * 2)
    policy.eval()
    assert torch.equal(view(batch), policy.base.predict_normalized(batch))  # the module view is the base, exactly
    opt = torch.optim.Adam(policy.param_groups(lr=1e-2), lr=1e-2)
    policy.train()
    for step in range(3):
        opt.zero_grad()
        policy(make_batch(seed=step))[0].backward()
        opt.step()
    policy.eval()
    out = policy.export_peft(tmp_path / "adapter", TASKS[1])
    cfg = json.loads((out / ADAPTER_CONFIG).read_text())
    assert (cfg["r"], cfg["lora_alpha"], cfg["target_modules"]) == (4, 4.0, TARGETS)
    assert cfg["modules_to_save"] == ["head.0"]
    tensors = load_file(str(out / ADAPTER_WEIGHTS))
    a = tensors["base_model.model.transformer.layers.0.ff1.lora_A.weight"]
    b = tensors["base_model.model.transformer.layers.0.ff1.lora_B.weight"]
    assert a.shape == (4, 16) and b.shape == (32, 4) and b.abs().sum() > 0, "trained adapters are nonzero"
    assert not torch.equal(tensors["base_model.model.head.0.weight"], policy.base.weights.params()["head.0.weight"])
    pm = peft.PeftModel.from_pretrained(policy.peft_view(), str(out)).eval()
    theirs = pm(batch)
    ours = policy.predict_normalized(batch)
    assert not torch.allclose(theirs, policy.base.predict_normalized(batch), atol=1e-4)
    torch.testing.assert_close(theirs, ours, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="already exists"):
        policy.export_peft(out, TASKS[1])


@pytest.mark.parametrize("name", NAMES)
def test_a_base_with_a_diffusion_head(name, tiny_text, tmp_path):
    """The action head is the base's kind: a trainable copy of its diffusion MLP samples like the base at init."""
    torch.manual_seed(0)
    base = make_policy("monolithic", "cpu", text=tiny_text, head="diffusion", diffusion_steps=5, diffusion_hidden=32,
                       diffusion_time_dim=8, **BASE_SIZES).eval()
    folder = base.save_pretrained(tmp_path / "base")
    policy = adapted(name, tiny_text, folder)
    assert policy.config.head == "diffusion" and len(list(policy.head.parameters())) == 6
    batch = make_batch()
    torch.manual_seed(3)
    ours = policy.eval().predict_action_chunk(batch)
    torch.manual_seed(3)
    assert torch.equal(ours, base.predict_action_chunk(batch))
    loss, _ = policy.train()(batch)
    loss.backward()
    assert all(p.grad is not None for p in policy.head.parameters())
    view = policy.eval().peft_view()  # (building it draws random numbers: before seeding)
    torch.manual_seed(3)
    view = view(batch)
    torch.manual_seed(3)
    assert torch.equal(view, base.predict_normalized(batch))


# ---- learning ---------------------------------------------------------------------------------------------------


@pytest.fixture
def two_task_batch():
    batch = make_batch(B=8, seed=5, instructions=[TASKS[0]] * 4 + [TASKS[1]] * 4)
    chunks = torch.rand(2, 4, 4, generator=torch.Generator().manual_seed(7)) * 2 - 1  # one target chunk per task
    batch[keys.ACTION] = chunks[torch.tensor([0] * 4 + [1] * 4)]
    return batch


def test_overfits_two_tasks_with_the_adapters_alone(tiny_text, base_dir, two_task_batch):
    """8 frames of 2 tasks, one target chunk per task, the action head frozen: only the generated adapters move
    the actions. 100 Adam steps must cut the loss 5x (measured 22x; with no gradient reaching the hypernetwork
    the loss would not move)."""
    policy = adapted("hyperlora", tiny_text, base_dir, train_head=False).train()
    first, final = overfit(policy, two_task_batch, steps=100, lr=3e-3)
    assert final < first / 5, f"loss {first:.3f} -> {final:.3f}"


# ---- the command line ----------------------------------------------------------------------------------------


def test_cli_lora_export(tiny_text, base_dir, tmp_path, capsys):
    policy = adapted("hyperlora", tiny_text, base_dir)
    perturb(policy)
    run = tmp_path / "run"
    policy.save_pretrained(run / "policy")
    assert main(["lora", "export", "--run", str(run), "--instruction", "grab the puck", "--out",
                 str(tmp_path / "a")]) == 0
    assert "hyperlora adapters of 'grab the puck' for 4 layers" in capsys.readouterr().out
    tensors = load_file(str(tmp_path / "a" / ADAPTER_WEIGHTS))
    ours = policy.eval().task_adapters("grab the puck")
    for p, (a, b) in ours.items():
        torch.testing.assert_close(tensors[f"base_model.model.{p}.lora_A.weight"], a)
        torch.testing.assert_close(tensors[f"base_model.model.{p}.lora_B.weight"], b)
    hv = make_policy("hypervla", "cpu", text=tiny_text, **TINY["hypervla"]).save_pretrained(tmp_path / "hv")
    st = adapted("st-lora", tiny_text, base_dir).save_pretrained(tmp_path / "st")
    for argv, message in (
        (["--run", str(tmp_path / "nowhere")], "no such folder"),
        (["--run", str(tmp_path)], "no policy folder"),
        (["--run", str(hv)], "a 'hypervla' policy has no LoRA adapters"),
        (["--run", str(run), "--instruction", " "], "--instruction: empty"),
        (["--run", str(run), "--out", str(tmp_path / "a")], "already exists"),
        (["--run", str(st), "--instruction", "grab the puck"], "no adapter for task(s) ['grab the puck']"),
    ):
        full = ["lora", "export", "--instruction", "grab the puck", "--out", str(tmp_path / "b"), *argv]
        assert main(full) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)
        assert not (tmp_path / "b").exists(), "nothing half-written"


# ---- a base that reads the simulator state (obs: state) ------------------------------------------------------


ENV_DIM = 6


def set_state_stats(policy, seed):
    g = torch.Generator().manual_seed(seed)
    policy.set_stats({
        keys.OBS_STATE: {"mean": torch.randn(4, generator=g), "std": torch.rand(4, generator=g) + 0.5},
        keys.ACTION: {"mean": torch.randn(4, generator=g) * 0.1, "std": torch.rand(4, generator=g) + 0.5},
        keys.OBS_ENV_STATE: {"mean": torch.randn(ENV_DIM, generator=g), "std": torch.rand(ENV_DIM, generator=g) + 0.5},
    })


@pytest.mark.parametrize("name", NAMES)
def test_a_state_obs_base_is_adapted_with_its_state_encoder_frozen(name, tiny_text, tmp_path):
    torch.manual_seed(0)
    base = make_policy("monolithic", "cpu", text=tiny_text, **BASE_SIZES, obs="state", env_state_dim=ENV_DIM)
    set_state_stats(base, seed=1)
    base_dir = base.eval().save_pretrained(tmp_path / "base")
    policy = adapted(name, tiny_text, base_dir)
    assert policy.config.obs == "state" and policy.observation_key == keys.OBS_ENV_STATE
    assert policy.vision is policy.base.vision and not any(p.requires_grad for p in policy.vision.parameters())
    trained = {id(p) for g in policy.param_groups(1e-3) for p in g["params"]}
    assert not trained & {id(p) for p in policy.base.parameters()} and trained
    # the adaptation data's statistics reach the action head only: the frozen state encoder keeps the base's
    set_state_stats(policy, seed=5)
    assert torch.equal(policy.vision.mean, base.vision.mean) and torch.equal(policy.vision.std, base.vision.std)
    assert not torch.equal(policy.action_mean, base.action_mean)
    B = 3
    g = torch.Generator().manual_seed(0)
    batch = {**make_batch(B), keys.OBS_ENV_STATE: torch.randn(B, ENV_DIM, generator=g)}  # no frames read
    del batch[IMG]
    policy.train()
    loss, _ = policy(batch)
    loss.backward()
    assert all(p.grad is None for p in policy.base.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.parameters() if id(p) in trained)
    perturb(policy)
    policy.eval()
    loaded = load_policy(policy.save_pretrained(tmp_path / "p"), tiny_text)  # the base comes from its folder
    assert torch.equal(policy.predict_action_chunk(batch), loaded.predict_action_chunk(batch))
