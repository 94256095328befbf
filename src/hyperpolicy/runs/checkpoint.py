"""Checkpoints: ``config.json`` + ``model.safetensors`` + optimizer/normaliser/RNG state, nothing pickled.

Layout of one checkpoint (where it sits in a run directory: :mod:`hyperpolicy.runs.layout`)::

    RUN/checkpoints/iter_000010/         one checkpoint, built under a temp name and renamed (atomic)
        model.safetensors                policy weights
        optimizer.safetensors            optimizer tensors; param groups in state.json
        extra.safetensors                normaliser statistics and other arrays
        state.json                       step counters, ``done``, RNG states, optimizer param groups
        manifest.json                    sha256 of every file above
    RUN/checkpoints/last                 text file naming the newest good checkpoint (atomic rename)

``state["done"]`` is True in the checkpoint a trainer writes when the run's whole budget is spent;
:meth:`RunDir.is_complete` reads it.

A truncated or corrupt file fails the hash check with a :class:`CheckpointError` naming it; a failed
write never touches the previous checkpoint or the ``last`` pointer, and raises
:class:`~hyperpolicy.utils.io.WriteError` naming the file (a full disk is said so). Loading a *run* (rather than one
named checkpoint) falls back to the newest intact checkpoint when the newest is corrupt, and says so in
one line; every trainer's resume and every loader gets this from :func:`load_checkpoint`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from hyperpolicy.runs.errors import CheckpointError
from hyperpolicy.runs.layout import STATE, RunDir
from hyperpolicy.utils.io import WriteError, atomic_dir, atomic_write_text, sha256_file, writing

FILES = ("model.safetensors", "optimizer.safetensors", "extra.safetensors", STATE)


def optimizer_to_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list[dict]]:
    sd = opt.state_dict()
    tensors = {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"state/{idx}/{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return tensors, sd["param_groups"]


def optimizer_from_tensors(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], groups: list[dict]) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        _, idx, k = key.split("/", 2)
        state.setdefault(int(idx), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": groups})


def save_checkpoint(run_dir: str | os.PathLike, name: str, model: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None, extra: dict[str, np.ndarray | torch.Tensor],
                    state: dict[str, Any], keep: int = 3, weights: dict[str, torch.Tensor] | None = None) -> Path:
    """Write ``RUN/checkpoints/<name>`` atomically, then point ``last`` at it; prune old ones. ``weights``: the
    tensors of ``model.safetensors`` (default ``model.state_dict()``; an adapted VLA leaves out its frozen base)."""
    rd = RunDir(run_dir)
    ckpt_root = rd.checkpoints_dir
    final = rd.checkpoint_path(name)
    if final.exists():
        try:
            verify_checkpoint(final)
        except CheckpointError:  # a corrupt one that a resume fell back from: set it aside, write a good one
            rd.set_aside_checkpoint(name)
        else:
            raise CheckpointError(f"{final}: checkpoint already exists")
    weights = model.state_dict() if weights is None else weights
    for k, v in weights.items():
        if not torch.isfinite(v).all():
            raise CheckpointError(f"refusing to save {final}: parameter '{k}' has NaN/Inf values")
    groups: list[dict] = []
    opt_tensors: dict[str, torch.Tensor] = {}
    if optimizer is not None:
        opt_tensors, groups = optimizer_to_tensors(optimizer)
    files = {  # file -> how to write it (into the temporary folder)
        "model.safetensors": lambda f: save_file({k: v.detach().contiguous() for k, v in weights.items()}, str(f)),
        "optimizer.safetensors": lambda f: save_file({k: v.contiguous() for k, v in opt_tensors.items()}, str(f)),
        "extra.safetensors": lambda f: save_file(
            {k: torch.as_tensor(np.asarray(v)).contiguous() if not torch.is_tensor(v) else v.contiguous()
             for k, v in extra.items()}, str(f)),
        STATE: lambda f: f.write_text(json.dumps({**state, "optimizer_param_groups": groups})),
    }
    try:
        with atomic_dir(final) as tmp:
            for file, write in files.items():
                with writing(final / file):  # a full disk: a WriteError naming the file (not its temporary folder)
                    write(tmp / file)
            with writing(final / "manifest.json"):  # (the folder's rename makes it atomic)
                (tmp / "manifest.json").write_text(json.dumps({f: sha256_file(tmp / f) for f in FILES}, indent=2))
        atomic_write_text(rd.last_pointer, name + "\n")
    except WriteError as e:  # say what of the run is kept
        raise _kept_after(e, rd) from e.__cause__
    existing = sorted(p for p in ckpt_root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for old in existing[:-keep] if keep > 0 else []:
        if old.name != name:
            for f in old.iterdir():
                f.unlink()
            old.rmdir()
    return final


def _kept_after(e: WriteError, rd: RunDir) -> WriteError:
    """``e`` (a checkpoint that could not be written), saying which checkpoint of the run is kept."""
    try:
        last = rd.last_checkpoint()
    except CheckpointError:
        last = None
    kept = (f"the run's last checkpoint {last.name} is kept (resume the run with --resume)" if last is not None
            else "no checkpoint of this run was written")
    err = WriteError(f"{e}; {kept}")
    err.errno = e.errno
    return err


def resolve(run_or_ckpt: str | os.PathLike) -> Path:
    """A checkpoint directory from a run directory (its ``last`` pointer) or a checkpoint path."""
    p = Path(run_or_ckpt)
    if (p / "manifest.json").exists() or (p / "model.safetensors").exists():
        return p
    rd = RunDir(p)
    ckpt = rd.last_checkpoint()
    if ckpt is None:
        if rd.never_checkpointed():
            raise CheckpointError(rd.no_checkpoint_message())
        raise CheckpointError(f"{p}: no checkpoint found (missing {rd.last_pointer})")
    return ckpt


def verify_checkpoint(ckpt: Path) -> None:
    """Raise :class:`CheckpointError` naming the file unless every file of ``ckpt`` matches its manifest hash."""
    manifest_path = ckpt / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{manifest_path}: unreadable checkpoint manifest ({e})") from e
    for f in FILES:
        path = ckpt / f
        if not path.exists():
            raise CheckpointError(f"{path}: missing checkpoint file")
        if sha256_file(path) != manifest.get(f):
            raise CheckpointError(f"{path}: content does not match the manifest hash (truncated or corrupt)")


def _load_one(ckpt: Path) -> dict[str, Any]:
    verify_checkpoint(ckpt)
    try:
        model = load_file(str(ckpt / "model.safetensors"))
        optimizer = load_file(str(ckpt / "optimizer.safetensors"))
        extra = load_file(str(ckpt / "extra.safetensors"))
        state = json.loads((ckpt / STATE).read_text())
    except Exception as e:  # safetensors raises its own error type
        raise CheckpointError(f"{ckpt}: cannot read checkpoint: {e}") from e
    return {"model": model, "optimizer": optimizer, "optimizer_groups": state.pop("optimizer_param_groups", []),
            "extra": extra, "state": state, "path": ckpt}


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def load_checkpoint(run_or_ckpt: str | os.PathLike, checkpoint: str | None = None,
                    log: Callable[[str], None] = _stderr) -> dict[str, Any]:
    """Verify and load a checkpoint. Returns {model, optimizer, optimizer_groups, extra, state, path}.

    ``run_or_ckpt`` is a checkpoint directory (loaded as it is), or a run directory: then ``checkpoint``
    names one of its checkpoints (loaded as it is), or, when None, the newest intact checkpoint is loaded:
    the one ``last`` names, else, if that one is corrupt, the newest older one that verifies, with one
    line to ``log`` naming the corrupt checkpoint and the one used. When none verifies, the newest's
    error is raised."""
    p = Path(run_or_ckpt)
    if checkpoint is None and ((p / "manifest.json").exists() or (p / "model.safetensors").exists()):
        return _load_one(p)
    rd = RunDir(p)
    if checkpoint is not None:
        ckpt = rd.checkpoint_path(checkpoint)
        if not ckpt.is_dir():
            have = ", ".join(rd.checkpoint_names()) or "none"
            raise CheckpointError(f"{ckpt}: no such checkpoint (the run has: {have})")
        return _load_one(ckpt)
    newest = resolve(p)
    try:
        return _load_one(newest)
    except CheckpointError as error:
        for name in reversed(rd.checkpoint_names()):
            if name >= newest.name:
                continue
            try:
                loaded = _load_one(rd.checkpoint_path(name))
            except CheckpointError:
                continue
            log(f"{error}; using checkpoint {name}, the newest intact one")
            return loaded
        raise


def weights_mismatch(own: dict[str, torch.Tensor], tensors: dict[str, torch.Tensor]) -> str | None:
    """How saved ``tensors`` fail to fit a model's state dict ``own`` ("missing [...], unexpected [...], shape saved
    vs built [...]", the first few of each), or None when names and shapes all match."""
    missing, unexpected = sorted(set(own) - set(tensors)), sorted(set(tensors) - set(own))
    wrong = [f"{k} {tuple(tensors[k].shape)} vs {tuple(v.shape)}" for k, v in own.items()
             if k in tensors and tensors[k].shape != v.shape]
    if not (missing or unexpected or wrong):
        return None
    return f"missing {missing[:5]}, unexpected {unexpected[:5]}, shape saved vs built {wrong[:3]}"


def architecture_mismatch(config: Any, wrong: list[tuple[str, tuple[int, ...], tuple[int, ...]]],
                          where: str = "the run's config.json policy_config") -> str:
    """The message for saved weights whose shapes (``wrong``: name, saved, built) differ from what the policy
    ``config`` (a dataclass, read from ``where``) builds: the first tensors, and the config fields whose value is a
    size the built tensors have and the saved ones lack (the field that was changed is among them)."""
    built_dims, saved_dims = set(), set()
    for _, saved, built in wrong:
        for a, b in zip(saved, built):
            if a != b:
                saved_dims.add(a)
                built_dims.add(b)
        if len(saved) != len(built):
            built_dims.update(built)
    fields = []
    for f in dataclasses.fields(config) if dataclasses.is_dataclass(config) else ():
        v = getattr(config, f.name)
        values = v if isinstance(v, tuple | list) else (v,)
        if any(isinstance(x, int) and not isinstance(x, bool) and x in built_dims for x in values):
            fields.append(f"{f.name} = {json.dumps(list(v) if isinstance(v, tuple) else v)}")
    shown = ", ".join(f"{k} {list(a)} saved vs {list(b)} built" for k, a, b in wrong[:3])
    more = f" (and {len(wrong) - 3} more)" if len(wrong) > 3 else ""
    hint = (f"; fields with a built size: {', '.join(fields)} (one of them differs from the value the weights were "
            f"trained with)" if fields else "")
    return (f"the weights do not fit the {type(config).__name__} of {where}: {shown}{more}{hint}; the architecture "
            f"must stay as trained")


def load_model_weights(model: torch.nn.Module, tensors: dict[str, torch.Tensor], source: str,
                       expected: Iterable[str] | None = None, config: Any = None,
                       config_where: str = "the run's config.json policy_config") -> None:
    """Load ``tensors`` into ``model``; ``CheckpointError`` naming ``source`` unless they are exactly the model's
    state dict, or exactly ``expected`` (a subset of its keys: an adapted VLA's weights without the frozen base,
    which keeps what it has). ``config``: the policy config the model was built from (read from ``config_where``);
    tensors of other shapes then name its fields that may have changed (:func:`architecture_mismatch`)."""
    if config is not None:
        own = model.state_dict()
        wrong = [(k, tuple(tensors[k].shape), tuple(v.shape)) for k, v in own.items()
                 if k in tensors and tuple(tensors[k].shape) != tuple(v.shape)]
        if wrong:
            raise CheckpointError(f"{source}: {architecture_mismatch(config, wrong, config_where)}")
    if expected is not None:
        want = set(expected)
        missing = sorted(want - set(tensors))
        unexpected = sorted(set(tensors) - want)
        if missing or unexpected:
            raise CheckpointError(f"{source}: weights do not fit the model (missing {missing[:5]}, unexpected "
                                  f"{unexpected[:5]})")
    try:
        missing, unexpected = model.load_state_dict(tensors, strict=False)
    except CheckpointError as e:  # a model's own check (e.g. a changed architecture field): name the file too
        raise CheckpointError(f"{source}: {e}") from None
    except RuntimeError as e:  # torch's size mismatch list
        raise CheckpointError(f"{source}: weights do not fit the model (a changed architecture field?): "
                              f"{str(e).splitlines()[-1].strip()}") from None
    if expected is not None:
        missing = [k for k in missing if k in want]
    if missing or unexpected:
        raise CheckpointError(f"{source}: weights do not fit the model (missing {missing[:5]}, unexpected "
                              f"{unexpected[:5]})")
