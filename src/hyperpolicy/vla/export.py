"""``hyperpolicy vla export``: one episode's HyperVLA specialist as a single ONNX file (issue 11, section 5).

The hypernetwork runs once, with torch, on the instruction and the episode's first frame; what it generates
(the image-token projection, the policy-head Transformer and the action head) becomes graph constants beside the
shared vision encoder. The file then runs under onnxruntime alone, with no torch and no text encoder:

    inputs   image   (H, W, 3) uint8, the env's camera frame as rendered (obs 'image' runs), or
             env_state (E,) float32, the simulator's full state (obs 'state' runs)
             state   (S,) float32, the raw proprio (end effector + gripper), as the env gives it
    output   actions (K, A) float32, the next K actions in env units (state normalisation, [0, 1] scaling and
             action un-normalisation are inside the graph)

The model's ``metadata_props`` entry ``hyperpolicy`` holds JSON: the instruction, the first frame's sha256, the
env settings the run was trained with (camera, image size, episode limit), chunk size and the actions to execute
per chunk (``n_action_steps``), and the largest difference between onnxruntime and the torch specialist that the
export measured on the first frame. ``examples/run_vla_specialist.py`` drives a Meta-World episode with it.

The file is written atomically, and only after onnxruntime reproduced the torch specialist's actions on the given
first frame within ``tolerance``.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hyperpolicy.utils.io import atomic_path

FORMATS = ("onnx",)
META_KEY = "hyperpolicy"
FORMAT_NAME = "hyperpolicy-vla-specialist"
FORMAT_VERSION = 1
TOLERANCE = 1e-4
"""Largest accepted |onnxruntime - torch| action difference on the first frame (float32 graphs agree to ~1e-6)."""


class ExportError(ValueError):
    """The run, instruction or first frame cannot be exported; the message names the file or field."""


class SpecialistGraph(nn.Module):
    """A :class:`~hyperpolicy.vla.policies.hypervla.modeling.Specialist` of one episode as a function of the env's
    own arrays: (image (H, W, 3) uint8 | env_state (E,), state (S,)) -> actions (K, A)."""

    def __init__(self, specialist: nn.Module, obs: str):
        super().__init__()
        self.specialist, self.obs = specialist, obs

    def forward(self, observation: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.specialist(graph_input(observation, self.obs), state[None].float())[0]  # (K, A)


def graph_input(observation: torch.Tensor, obs: str) -> torch.Tensor:
    """The env array as the policy reads it: (H, W, 3) uint8 -> (1, 3, H, W) in [0, 1]; (E,) -> (1, E)."""
    if obs == "image":
        return observation.permute(2, 0, 1)[None].float() / 255.0
    return observation[None].float()


def read_first_frame(path: str | Path, obs: str, image_size: int, env_state_dim: int) -> np.ndarray:
    """The episode's first observation from ``path``: an image file (PNG, JPEG; RGB) or a ``.npy`` array; for obs
    'image' it must be (image_size, image_size, 3) uint8, for obs 'state' an (E,) array. Errors name the file."""
    p = Path(path)
    if not p.is_file():
        raise ExportError(f"--image {p}: no such file")
    if p.suffix.lower() == ".npy":
        try:
            arr = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ExportError(f"--image {p}: not a readable .npy array ({e})") from e
    else:
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(p) as im:
                arr = np.asarray(im.convert("RGB"))
        except (OSError, UnidentifiedImageError) as e:
            raise ExportError(f"--image {p}: not a readable image ({e})") from e
    if obs == "state":
        if arr.shape != (env_state_dim,) or not np.issubdtype(arr.dtype, np.number):
            raise ExportError(f"--image {p}: this run reads the environment state: expected a ({env_state_dim},) "
                              f".npy array, got shape {arr.shape} {arr.dtype}")
        if not np.isfinite(arr).all():
            raise ExportError(f"--image {p}: the environment state holds NaN or infinite values")
        return arr.astype(np.float32)
    want = (image_size, image_size, 3)
    if arr.shape != want:
        raise ExportError(f"--image {p}: expected a {image_size}x{image_size} RGB frame (the run's image size; shape "
                          f"{want}), got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ExportError(f"--image {p}: expected uint8 pixels as the env renders them, got {arr.dtype}")
    return np.ascontiguousarray(arr)


def check_exportable(run) -> None:
    """Refuse runs that have no per-episode specialist to write, naming the run's config file."""
    policy, cfg = run.policy, run.policy.config
    where = Path(run.path) / "config.json"
    name = type(policy).name
    if name in ("hyperlora", "mt-lora", "st-lora"):
        raise ExportError(f"{where}: a '{name}' run adapts a monolithic VLA with LoRA adapters; write its adapters "
                          f"with `hyperpolicy lora export` (vla export writes HyperVLA specialists)")
    if name != "hypervla":
        raise ExportError(f"{where}: a '{name}' run has no hypernetwork and generates no specialist; "
                          f"vla export writes HyperVLA specialists (policy 'hypervla')")
    if getattr(cfg, "head", "mse") != "mse":
        raise ExportError(f"{where}: head '{cfg.head}': the diffusion head samples noise in a loop, which is not one "
                          f"static graph; export a run with the MSE head")


@torch.no_grad()
def export_specialist(run, instruction: str, first_frame: np.ndarray, out: str | Path, fmt: str = "onnx",
                      tolerance: float = TOLERANCE) -> dict[str, Any]:
    """Generate ``run``'s specialist for ``instruction`` and ``first_frame`` (as :func:`read_first_frame` returns
    it), write it to ``out`` as ONNX after checking it against torch, and return the metadata written."""
    import onnx
    import onnxruntime as ort

    if fmt not in FORMATS:
        raise ExportError(f"--format {fmt!r}: expected one of {list(FORMATS)}")
    if not isinstance(instruction, str) or not instruction.strip():
        raise ExportError("--instruction: expected a non-empty sentence")
    check_exportable(run)
    policy, cfg = run.policy, run.policy.config
    policy.eval()
    obs = getattr(cfg, "obs", "image")
    obs_t = torch.from_numpy(np.array(first_frame))  # a writable copy (PIL's arrays are read-only)
    specialist = policy.generate(instruction, graph_input(obs_t, obs))  # the one HN call of the episode
    graph = SpecialistGraph(specialist, obs).eval()
    state = torch.zeros(cfg.state_dim) + policy.state_mean.cpu().float()  # a typical proprio: the data's mean
    expected = graph(obs_t, state).numpy()  # (K, A)
    if not np.isfinite(expected).all():
        raise ExportError(f"{Path(run.path) / 'config.json'}: the specialist's actions on the first frame are not "
                          f"finite (NaN weights in the checkpoint?)")
    in_name = "image" if obs == "image" else "env_state"
    env = dict(run.info.get("env", {}))
    meta = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION, "policy": type(policy).name,
        "instruction": instruction, "first_frame_sha256": hashlib.sha256(first_frame.tobytes()).hexdigest(),
        "run": str(Path(run.path).resolve()), "checkpoint": run.info.get("checkpoint"), "step": int(run.step),
        "obs": obs, "inputs": {in_name: list(first_frame.shape), "state": [int(cfg.state_dim)]},
        "input_dtypes": {in_name: str(first_frame.dtype), "state": "float32"},
        "output": {"actions": [int(cfg.chunk_size), int(cfg.action_dim)]},
        "chunk_size": int(cfg.chunk_size), "n_action_steps": int(cfg.n_action_steps),
        "suite": env.get("suite"), "camera": env.get("camera"), "image_size": env.get("image_size"),
        "max_episode_steps": env.get("max_episode_steps"), "training_tasks": list(env.get("env_names") or []),
        "generated_params": int(specialist.num_params),
    }
    out = Path(out)
    with atomic_path(out, suffix=".onnx") as tmp:
        with warnings.catch_warnings():  # batch-1 trace of one episode's graph: the tracer's notices say nothing
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(graph, (obs_t, state), str(tmp), input_names=[in_name, "state"],
                              output_names=["actions"], dynamo=False, opset_version=17)
        sess = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
        got = sess.run(None, {in_name: first_frame, "state": state.numpy()})[0]
        diff = float(np.abs(got - expected).max())
        if not diff <= tolerance:
            raise ExportError(f"{out}: onnxruntime's actions differ from torch's by {diff:.3g} (> {tolerance:g}) on "
                              f"the first frame; nothing was written")
        meta["max_abs_diff_vs_torch"] = diff
        model = onnx.load(str(tmp))
        entry = model.metadata_props.add()
        entry.key, entry.value = META_KEY, json.dumps(meta)
        onnx.save(model, str(tmp))
    return meta

