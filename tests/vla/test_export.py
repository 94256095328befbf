"""``hyperpolicy vla export``: one episode's HyperVLA specialist as one ONNX file. onnxruntime reproduces the torch
specialist, the file runs with torch unimportable, the example drives a Meta-World episode with it, and bad input
gets a one-line error with no file left behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from hyperpolicy.cli import main
from hyperpolicy.runtime import SpecialistError, VLASpecialist
from hyperpolicy.vla.evaluate import frame_tensor
from hyperpolicy.vla.export import export_specialist, read_first_frame
from hyperpolicy.vla.train import VLATrainConfig, load_vla_run, train

from .vla_data import SIZE, TINY, gl_unavailable_reason, write_dataset

ROOT = Path(__file__).resolve().parents[2]
INSTRUCTION = "Reach the goal position."


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_text_dir):
    """Tiny runs of 3 steps (16 px corner camera): HyperVLA, HyperVLA with the diffusion head, the base policy."""
    root = tmp_path_factory.mktemp("vla_export")
    data = write_dataset(root / "demos")
    out = {"data": data}
    text = {"text_encoder": str(tiny_text_dir)}
    for name, policy, extra in (("hypervla", "hypervla", text), ("base", "base", {}),
                                ("diffusion", "hypervla", {**text, "head": "diffusion", "diffusion_steps": 3,
                                                           "diffusion_hidden": 16, "diffusion_time_dim": 8})):
        cfg = VLATrainConfig(data=str(data), policy=policy, policy_overrides={**TINY[policy], **extra}, steps=3,
                             batch_size=4, warmup_steps=1, log_every=1, progress=False)
        out[name] = train(cfg, root / name, log=lambda s: None)
    return out


def _frame(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)


def _torch_chunk(run, first: np.ndarray, frame: np.ndarray, state: np.ndarray) -> np.ndarray:
    specialist = run.policy.generate(INSTRUCTION, frame_tensor(first))
    return specialist(frame_tensor(frame), torch.from_numpy(state)[None])[0].numpy()


def test_onnxruntime_reproduces_the_torch_specialist(runs, tmp_path):
    run = load_vla_run(runs["hypervla"])
    first = _frame(0)
    meta = export_specialist(run, INSTRUCTION, first, tmp_path / "s.onnx")
    pi = VLASpecialist.load(tmp_path / "s.onnx")
    assert pi.meta == meta and pi.instruction == INSTRUCTION
    assert meta["inputs"] == {"image": [SIZE, SIZE, 3], "state": [4]} and meta["output"]["actions"][1] == 4
    assert meta["camera"] == "corner" and meta["image_size"] == SIZE and meta["step"] == 3
    assert meta["max_abs_diff_vs_torch"] <= 1e-4
    assert meta["generated_params"] == run.policy.generate(INSTRUCTION, frame_tensor(first)).num_params
    rng = np.random.default_rng(1)
    for k in range(4):  # later frames and states of the episode, not only the first
        frame, state = _frame(10 + k), rng.normal(size=4).astype(np.float32) * 2
        got = pi(frame, state)
        want = _torch_chunk(run, first, frame, state)
        assert got.shape == (run.policy.config.chunk_size, 4)
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-4)
    assert pi.matches_first_frame(first) and not pi.matches_first_frame(_frame(1))


def test_the_specialist_depends_on_the_first_frame_and_instruction(runs, tmp_path):
    run = load_vla_run(runs["hypervla"])
    frame, state = _frame(5), np.zeros(4, np.float32)
    outs = []
    for i, (text, first) in enumerate(((INSTRUCTION, _frame(0)), (INSTRUCTION, _frame(1)), ("Press the button.",
                                                                                           _frame(0)))):
        export_specialist(run, text, first, tmp_path / f"{i}.onnx")
        outs.append(VLASpecialist.load(tmp_path / f"{i}.onnx")(frame, state))
    assert not np.allclose(outs[0], outs[1]) and not np.allclose(outs[0], outs[2])


def test_cli_export_from_a_png_and_run_without_torch(runs, tmp_path, capsys):
    first = _frame(3)
    png, out = tmp_path / "first.png", tmp_path / "spec" / "reach.onnx"
    Image.fromarray(first).save(png)
    assert main(["vla", "export", "--run", str(runs["hypervla"]), "--instruction", INSTRUCTION, "--image", str(png),
                 "--format", "onnx", "--out", str(out)]) == 0
    assert f"specialist written to {out}" in capsys.readouterr().out
    state = np.linspace(-1, 1, 4).astype(np.float32)
    want = _torch_chunk(load_vla_run(runs["hypervla"]), first, first, state)
    code = ("import sys, json, numpy as np; sys.modules['torch'] = None\n"  # any torch import fails
            "from hyperpolicy.runtime import VLASpecialist\n"
            f"pi = VLASpecialist.load({str(out)!r})\n"
            "from PIL import Image\n"
            f"frame = np.asarray(Image.open({str(png)!r}).convert('RGB'))\n"
            f"print(json.dumps({{'first': pi.matches_first_frame(frame), "
            f"'chunk': pi(frame, np.array({state.tolist()}, np.float32)).tolist()}}))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["first"]
    np.testing.assert_allclose(np.array(got["chunk"]), want, atol=1e-5, rtol=1e-4)


def _fails(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1
    return err


def test_bad_input_is_named_and_writes_nothing(runs, tmp_path, capsys):
    good = tmp_path / "first.png"
    Image.fromarray(_frame(0)).save(good)
    out = tmp_path / "o" / "s.onnx"
    base = ["vla", "export", "--instruction", INSTRUCTION, "--out", str(out)]
    hv = [*base, "--run", str(runs["hypervla"])]
    big = tmp_path / "big.png"
    Image.fromarray(np.zeros((SIZE * 2, SIZE * 2, 3), np.uint8)).save(big)
    assert f"--image {big}: expected a 16x16 RGB frame" in _fails([*hv, "--image", str(big)], capsys)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    assert f"--image {junk}: not a readable image" in _fails([*hv, "--image", str(junk)], capsys)
    assert "--image nope.png: no such file" in _fails([*hv, "--image", "nope.png"], capsys)
    floats = tmp_path / "floats.npy"
    np.save(floats, np.zeros((SIZE, SIZE, 3), np.float32))
    assert "expected uint8 pixels" in _fails([*hv, "--image", str(floats)], capsys)
    err = _fails([*base, "--run", str(runs["base"]), "--image", str(good)], capsys)
    assert "a 'base' run has no hypernetwork" in err and str(runs["base"]) in err
    err = _fails([*base, "--run", str(runs["diffusion"]), "--image", str(good)], capsys)
    assert "head 'diffusion'" in err
    assert "holds no run" in _fails([*base, "--run", str(tmp_path / "none"), "--image", str(good)], capsys)
    err = _fails(["vla", "export", "--run", str(runs["hypervla"]), "--instruction", " ", "--image", str(good),
                  "--out", str(out)], capsys)
    assert "--instruction: expected a non-empty sentence" in err
    err = _fails([*hv[:-4], "--out", str(tmp_path), "--run", str(runs["hypervla"]), "--image", str(good)], capsys)
    assert "is a directory" in err
    assert not out.parent.exists() or not any(out.parent.iterdir())


def test_a_truncated_or_foreign_file_is_refused_by_the_runtime(runs, tmp_path):
    run = load_vla_run(runs["hypervla"])
    export_specialist(run, INSTRUCTION, _frame(0), tmp_path / "s.onnx")
    data = (tmp_path / "s.onnx").read_bytes()
    (tmp_path / "cut.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(SpecialistError, match="cut.onnx: not a readable ONNX model"):
        VLASpecialist.load(tmp_path / "cut.onnx")
    pi = VLASpecialist.load(tmp_path / "s.onnx")
    with pytest.raises(SpecialistError, match=r"input 'image' must have shape \(16, 16, 3\)"):
        pi(np.zeros((8, 8, 3), np.uint8), np.zeros(4, np.float32))
    with pytest.raises(SpecialistError, match="input 'state' holds NaN"):
        pi(_frame(0), np.full(4, np.nan, np.float32))
    with pytest.raises(SpecialistError, match="no such file"):
        VLASpecialist.load(tmp_path / "missing.onnx")


def test_read_first_frame_accepts_npy_frames(tmp_path):
    f = tmp_path / "f.npy"
    np.save(f, _frame(2))
    assert np.array_equal(read_first_frame(f, "image", SIZE, 39), _frame(2))
    np.save(f, np.zeros(39))
    assert read_first_frame(f, "state", SIZE, 39).dtype == np.float32


@pytest.mark.render
def test_the_example_drives_a_metaworld_episode_with_the_exported_specialist(runs, tmp_path):
    reason = gl_unavailable_reason()
    if reason is not None:
        pytest.skip(f"no offscreen OpenGL backend: {reason}")
    example = ROOT / "examples" / "run_vla_specialist.py"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    png, spec = tmp_path / "first.png", tmp_path / "reach.onnx"

    def py(*argv):
        return subprocess.run([sys.executable, str(example), *argv], capture_output=True, text=True, timeout=300,
                              env=env)

    r = py("frame", "--task", "reach-v3", "--seed", "1000", "--image-size", str(SIZE), "--out", str(png))
    assert r.returncode == 0, r.stderr
    assert main(["vla", "export", "--run", str(runs["hypervla"]), "--instruction", INSTRUCTION, "--image", str(png),
                 "--out", str(spec)]) == 0
    r = py("run", str(spec), "--task", "reach-v3", "--seed", "1000", "--max-steps", "6", "--gif",
           str(tmp_path / "ep.gif"))
    assert r.returncode == 0, r.stderr
    assert "does not start from the frame" not in r.stdout  # the same seed renders the same first frame
    assert "after 6 steps" in r.stdout or "success after" in r.stdout
    assert "torch imported: False" in r.stdout and (tmp_path / "ep.gif").stat().st_size > 0
    r = py("run", str(spec), "--task", "reach-v3", "--seed", "1001", "--max-steps", "2")
    assert r.returncode == 0 and "does not start from the frame" in r.stdout
    r = py("run", str(tmp_path / "missing.onnx"), "--task", "reach-v3")
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr


def test_a_state_observation_specialist_exports_too(tiny_text, tmp_path):
    from types import SimpleNamespace

    from hyperpolicy.vla.policies import make_policy

    torch.manual_seed(0)
    policy = make_policy("hypervla", "cpu", text=tiny_text, **{**TINY["hypervla"], "obs": "state", "env_state_dim": 6,
                                                               "state_tokens": 2, "state_token_dim": 8}).eval()
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(torch.randn_like(p) * 0.05)  # leave Bias-HyperInit's task-independent start
    run = SimpleNamespace(policy=policy, path=tmp_path, step=0, info={"env": {"camera": "corner", "image_size": 16}})
    first = np.random.default_rng(0).normal(size=6).astype(np.float32)
    meta = export_specialist(run, INSTRUCTION, first, tmp_path / "state.onnx")
    assert meta["obs"] == "state" and meta["inputs"] == {"env_state": [6], "state": [4]}
    pi = VLASpecialist.load(tmp_path / "state.onnx")
    env_state, proprio = np.random.default_rng(1).normal(size=(2, 6)).astype(np.float32)
    specialist = policy.generate(INSTRUCTION, torch.from_numpy(first))
    want = specialist(torch.from_numpy(env_state)[None], torch.from_numpy(proprio[:4])[None])[0].numpy()
    np.testing.assert_allclose(pi(env_state, proprio[:4]), want, atol=1e-5, rtol=1e-4)
    assert pi.matches_first_frame(first)


def test_lora_runs_are_pointed_to_lora_export(tmp_path):
    from types import SimpleNamespace

    from hyperpolicy.vla.export import ExportError, check_exportable
    from hyperpolicy.vla.policies.hyperlora.modeling import HyperLoRAPolicy

    policy = object.__new__(HyperLoRAPolicy)  # only its class is read before the refusal
    object.__setattr__(policy, "__dict__", {"config": SimpleNamespace(head="mse")})
    with pytest.raises(ExportError, match="'hyperlora' run adapts a monolithic VLA.*hyperpolicy lora export"):
        check_exportable(SimpleNamespace(policy=policy, path=tmp_path))
