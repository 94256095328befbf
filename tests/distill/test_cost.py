"""Cost rows (thesis Table 7.1 columns): parameter and FLOPs values checked by hand on tiny networks.

Shapes: L = 12 limb slots, J = 2 joints per limb, S = 17 state and C = 35 context features per limb.
Latencies are timings: only their presence is checked.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hyperpolicy.distill.cost import robot_obs, specialist_row, student_row, torch_policy_row
from hyperpolicy.distill.train import load_student
from hyperpolicy.keys import OBS_CONTEXT, OBS_PROPRIO
from hyperpolicy.morphology.mjcf import from_mjcf
from hyperpolicy.nn.flops import measured_flops
from hyperpolicy.nn.transformer import padded_tokens
from hyperpolicy.policies import build_policy, make_policy_config

from .conftest import TINY_HD, TINY_TF

L, J, S, C = 12, 2, 17, 35


@pytest.fixture(autouse=True)
def few_timings(monkeypatch):
    """Latencies are not checked here: time a few calls instead of hundreds."""
    import hyperpolicy.distill.cost as cost

    real = cost.median_us
    monkeypatch.setattr(cost, "median_us", lambda fn, n=300, warmup=20: real(fn, n=3, warmup=1))


@pytest.fixture(scope="module")
def obs(robots) -> dict[str, torch.Tensor]:
    """A batch-1 observation of a generated robot (raw, as the rows only count operations)."""
    return {k: torch.from_numpy(v) for k, v in robot_obs(robots[0], "flat", {}, None).items()}


def row_for(name: str, obs, **overrides) -> tuple[dict, torch.nn.Module]:
    torch.manual_seed(0)
    policy = build_policy(name, make_policy_config(name, **overrides)).eval()
    return torch_policy_row(name, policy, obs), policy


def numel(module: torch.nn.Module, skip: tuple[str, ...] = ()) -> int:
    return sum(p.numel() for n, p in module.named_parameters() if not n.startswith(skip))


def assert_timings(row: dict) -> None:
    assert row["eager_us"] > 0
    assert (row["onnx_us"] is not None and row["onnx_us"] > 0 and row["onnx_note"] == "") or \
        (row["onnx_us"] is None and row["onnx_note"].startswith("export failed"))


def assert_deployed_step(row: dict, policy, obs) -> None:
    """A generating policy's row times the deployed step (generation once, reused), and the regenerating
    step apart; the deployed step acts exactly as ``action_mean``."""
    from hyperpolicy.distill.cost import _deployed_mean

    generated = policy.actor.generation(obs)
    assert generated is not None
    assert torch.equal(_deployed_mean(policy, obs, generated), policy.action_mean(obs))
    # the deployed step runs no generation: its FLOPs are the row's, measured directly (same basis as eager_us;
    # cost rows count every max_limbs token, padding included)
    with padded_tokens():
        assert measured_flops(lambda: _deployed_mean(policy, obs, generated)) == row["flops_counter"]
    assert row["eager_us_regen"] > 0 and row["generation_us"] > 0
    assert (row["onnx_us_regen"] is not None and row["onnx_note_regen"] == "") or \
        row["onnx_note_regen"].startswith("export failed")
    assert_timings(row)


def test_deployed_onnx_step_of_a_generating_policy_matches_eager(obs, tmp_path):
    """The ONNX graph timed for a generating policy is its deployed step: generated tensors as constants."""
    import onnxruntime as ort

    from hyperpolicy.distill.cost import _ActorWrapper

    _, policy = row_for("modumorph", obs, **TINY_TF, fa=True, hn=True, fa_hidden=8, hn_hidden=8)
    keys = [OBS_PROPRIO, OBS_CONTEXT]
    with torch.no_grad():  # as the cost rows generate
        generated = policy.actor.generation(obs)
    wrapper = _ActorWrapper(policy, keys, {k: v for k, v in obs.items() if k not in keys}, generated)
    path = tmp_path / "m.onnx"
    torch.onnx.export(wrapper, tuple(obs[k] for k in keys), str(path), input_names=keys, output_names=["action"],
                      dynamo=False, opset_version=17)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {i.name: obs[i.name].numpy() for i in sess.get_inputs()}
    out = sess.run(None, feed)[0]
    np.testing.assert_allclose(out, policy.action_mean(obs).detach().numpy(), rtol=1e-4, atol=1e-5)


def test_a_policy_that_generates_nothing_has_no_regeneration_columns(obs):
    row, _ = row_for("metamorph", obs, **TINY_TF)
    assert not any(k.endswith("_regen") for k in row)


def test_mlp_row_counts_by_hand(obs):
    row, policy = row_for("mlp", obs, hidden=(8,))  # no context: the L*S flattened states -> 8 -> L*J
    assert row["params_total"] == row["params_per_step"] == numel(policy.actor) == (L * S * 8 + 8) + (8 * L * J + L * J)
    assert row["flops_analytic"] == row["flops_counter"] == 2 * (L * S * 8 + 8 * L * J) == 3648
    assert "generation_flops" not in row
    assert_timings(row)
    row, policy = row_for("multi_robot_mlp", obs, hidden=(8, 4))  # state and context per limb
    assert row["params_total"] == numel(policy.actor) == (L * (S + C) * 8 + 8) + (8 * 4 + 4) + (4 * L * J + L * J)
    assert row["flops_analytic"] == row["flops_counter"] == 2 * (L * (S + C) * 8 + 8 * 4 + 4 * L * J) == 10240


def test_transformer_rows_match_the_counter_with_and_without_fixed_attention(obs):
    d, ff = TINY_TF["d_model"], TINY_TF["d_ff"]  # one layer
    embed, decode = 2 * L * (S + C) * d, 2 * L * d * J
    qk, vo, scores, ffn = 2 * (2 * L * d * d), 2 * (2 * L * d * d), 2 * (2 * L * L * d), 2 * (2 * L * d * ff)
    row, _ = row_for("metamorph", obs, **TINY_TF)
    assert row["flops_analytic"] == row["flops_counter"] == embed + qk + vo + scores + ffn + decode == 79104
    assert "generation_flops" not in row
    # fixed attention: q/k and the attention scores depend on the morphology only and move into the one
    # generation call per robot; per step softmax(QK) @ V stays (half of `scores`)
    row, policy = row_for("modumorph", obs, **TINY_TF, fa=True, hn=False, fa_hidden=8)
    assert row["flops_analytic"] == row["flops_counter"] == embed + vo + scores // 2 + ffn + decode == 62208
    # per step the fixed-attention encoder (context MLP) and the q/k projections with their LayerNorm do not run
    fa_once = ("fa_context", "encoder.layers.0.attn.q.", "encoder.layers.0.attn.k.", "encoder.layers.0.ln_qk")
    qk_dim = 8  # fa_hidden
    assert row["params_per_step"] == numel(policy.actor, skip=fa_once) == numel(policy.actor) - (
        numel(policy.actor.fa_context) + 2 * (qk_dim * d + d) + 2 * qk_dim)
    assert row["generation_flops"] > 0
    with padded_tokens():
        full = measured_flops(lambda: policy.action_mean(obs))  # generates again inside every call
    assert row["flops_counter"] + row["generation_flops"] == full
    assert row["flops_counter_regen"] == full  # the per-step-regeneration figure, shown apart
    assert_deployed_step(row, policy, obs)


def test_hypernetwork_row_counts_the_generated_weights_per_step(obs):
    row, policy = row_for("modumorph", obs, **TINY_TF, fa=False, hn=True, hn_hidden=8)
    d = TINY_TF["d_model"]
    generated = L * ((S + C) * d + d + d * J + J)  # per-limb embedding and decoder for every slot
    hypernet = ("hn_context", "hn_head")
    assert row["params_total"] == numel(policy.actor)
    assert row["params_per_step"] == numel(policy.actor, skip=hypernet) + generated
    assert 0 < numel(policy.actor, skip=hypernet) < numel(policy.actor)  # the prefixes name the hypernetwork
    assert row["flops_analytic"] == row["flops_counter"] == 79104  # the same per-step maths as MetaMorph
    assert row["generation_flops"] > 0
    assert row["flops_counter_regen"] == row["flops_counter"] + row["generation_flops"]
    assert_deployed_step(row, policy, obs)


def test_specialist_row_counts_by_hand(student_dir, robots):
    run = load_student(student_dir)
    robot = robots[3]  # held out
    n = from_mjcf(robot).num_limbs
    h0, h1 = TINY_HD["base_hidden"]
    row = specialist_row("hd", run, robot)
    assert row["num_limbs"] == n
    assert row["params_per_step"] == (n * S * h0 + h0) + (h0 * h1 + h1) + (h1 * n * J + n * J)
    assert row["params_total"] == numel(run.policy.actor)
    assert row["flops_analytic"] == row["flops_counter"] == 2 * (n * S * h0 + h0 * h1 + h1 * n * J)
    assert row["flops_analytic_max_limbs"] == 2 * (L * S * h0 + h0 * h1 + h1 * L * J)
    assert row["generation_flops"] > row["flops_analytic"]  # the HN call is much bigger than one step
    assert row["numpy_us"] > 0 and row["generation_us"] > 0
    assert_timings(row)


def test_student_row_of_a_non_hypernetwork_student_is_its_torch_row(data_dir, robots, tmp_path):
    from hyperpolicy.distill.config import DistillConfig
    from hyperpolicy.distill.train import distill

    cfg = DistillConfig(data=str(data_dir), student="multi_robot_mlp", epochs=1, batch_size=48,
                        student_overrides={"hidden": (8,)})
    run = load_student(distill(cfg, tmp_path / "mlp", log=lambda s: None))
    row = student_row("mlp", run, robots[3])
    assert row["params_total"] == row["params_per_step"] == numel(run.policy.actor)
    assert row["params_total"] == (L * (S + C) * 8 + 8) + (8 * L * J + L * J)
    assert row["flops_analytic"] == row["flops_counter"] == 2 * (L * (S + C) * 8 + 8 * L * J)
    assert np.isfinite(row["eager_us"])
