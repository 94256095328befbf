"""The layout of a run directory, written down once.

Every trainer (PPO, distillation, and the behaviour-cloning trainers to come) writes the same tree::

    RUN/config.json              the run's full config + "kind" (which trainer wrote it); the architecture
                                 comes from here on resume and load, never from flags
    RUN/context_bounds.json      morphology-context scaling of the training robots (locomotion runs)
    RUN/robots/<name>.xml        copies of the training robots; config.json names them relative to RUN, so the
                                 run still resolves them after it moves (:meth:`RunDir.store_robots`)
    RUN/metrics.jsonl            one JSON row per logged iteration / epoch
    RUN/tb/                      TensorBoard event files
    RUN/checkpoints/<name>/      atomic checkpoints (:mod:`hyperpolicy.runs.checkpoint`)
    RUN/checkpoints/last         text file naming the newest good checkpoint
    RUN/pretrained/<checkpoint>/ the run's EMA policy at that checkpoint as a ``save_pretrained`` folder, written
                                 once when another run adapts it (``vla train --pretrained RUN``) and shared
    RUN/checkpoints/.set-aside-<name>/   a checkpoint that a resume from an older one set aside (corrupt, or
                                 newer than the one resumed from); kept for inspection, ignored otherwise

Nothing else in the package spells these names: code asks a :class:`RunDir`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hyperpolicy.runs.errors import CheckpointError
from hyperpolicy.utils.io import atomic_write_bytes, atomic_write_json, atomic_write_text

CONFIG = "config.json"
CONTEXT_BOUNDS = "context_bounds.json"
METRICS = "metrics.jsonl"
TENSORBOARD = "tb"
LEROBOT = "lerobot"
CHECKPOINTS = "checkpoints"
LAST = "last"
STATE = "state.json"
ROBOTS = "robots"
PRETRAINED = "pretrained"
SET_ASIDE = ".set-aside-"
DDP_CHECK = "ddp_check.json"
STARTED = (CONTEXT_BOUNDS, ROBOTS, METRICS, TENSORBOARD, CHECKPOINTS, DDP_CHECK, CONFIG)
"""What a trainer writes into a run before its first checkpoint: removed again (:meth:`RunDir.discard_start`) when
that start failed, or when a new run takes the folder over (``config.json`` last: a discard cut short is redone)."""


KIND_NAMES = {"ppo": "a PPO run", "distill": "a distillation run", "vla": "a VLA run", "expert": "an expert"}
"""How messages name a run of each recorded ``kind`` (the trainers' own names for what they write)."""


def kind_name(kind: str) -> str:
    """``"a PPO run"`` for kind ``ppo``...; a kind no trainer here writes: ``"a '<kind>' run"``."""
    return KIND_NAMES.get(kind, f"a '{kind}' run")


class RunDir:
    """A run directory: where its files are, what kind of run it is, how far it got."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __fspath__(self) -> str:
        return str(self.path)

    # ---- where things are -------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        return self.path / CONFIG

    @property
    def context_bounds_path(self) -> Path:
        return self.path / CONTEXT_BOUNDS

    @property
    def robots_dir(self) -> Path:
        return self.path / ROBOTS

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS

    @property
    def tb_dir(self) -> Path:
        return self.path / TENSORBOARD

    @property
    def lerobot_dir(self) -> Path:
        """``RUN/lerobot/``: the policy as LeRobot describes one (a VLA run's config, features, statistics)."""
        return self.path / LEROBOT

    @property
    def checkpoints_dir(self) -> Path:
        return self.path / CHECKPOINTS

    @property
    def last_pointer(self) -> Path:
        return self.checkpoints_dir / LAST

    def checkpoint_path(self, name: str) -> Path:
        """``RUN/checkpoints/<name>``; a name that is a path (``/``, ``..``) or that resolves outside the run's
        checkpoints raises ``CheckpointError``: a run continues or is evaluated from its own checkpoints only."""
        from hyperpolicy.runs.errors import CheckpointError

        path = self.checkpoints_dir / str(name)
        if (not str(name) or Path(str(name)).name != str(name) or str(name) in (".", "..")
                or path.resolve().parent != self.checkpoints_dir.resolve()):
            have = ", ".join(self.checkpoint_names()) or "none"
            raise CheckpointError(f"--checkpoint {name}: not a checkpoint name of {self.path} (give one of the names "
                                  f"in {self.checkpoints_dir}: {have})")
        return path

    def pretrained_path(self, checkpoint: str) -> Path:
        """Where the policy of checkpoint ``checkpoint`` is exported for runs that adapt this one."""
        return self.path / PRETRAINED / checkpoint

    # ---- what it holds ---------------------------------------------------------------------
    def exists(self) -> bool:
        """True when a trainer has started this run (its ``config.json`` exists)."""
        return self.config_path.is_file()

    def has_checkpoint(self) -> bool:
        """True once a trainer has written a checkpoint here (the ``last`` pointer, a checkpoint, or one set aside);
        a checkpoint's temporary folder, left by a write that was cut short, does not count."""
        if self.last_pointer.is_file() or self.checkpoint_names():
            return True
        d = self.checkpoints_dir
        return d.is_dir() and any(p.name.startswith(SET_ASIDE) for p in d.iterdir())

    def never_checkpointed(self) -> bool:
        """True for a run that a trainer began (its ``config.json`` exists) but that stopped before writing its
        first checkpoint: a failed start (a NaN loss, a full disk, an error in the first iteration, a kill)."""
        return self.exists() and not self.has_checkpoint()

    def no_checkpoint_message(self) -> str:
        """What a resume of a run that :meth:`never_checkpointed` says."""
        return (f"{self.path}: no checkpoint was ever written (the run stopped before its first one), so there is "
                f"nothing to resume or load; start the run afresh (its training command without --resume)")

    def claim_for_new_run(self, what: str = "run", extra: Iterable[str] = ()) -> bool:
        """Before a new run writes into this folder (whose lock the caller holds): a folder that holds a run (a
        checkpoint) raises ``FileExistsError``; one that a failed start left (``config.json`` without a
        checkpoint) is taken over: what that start wrote is removed (:meth:`discard_start`, with ``extra``). A
        ``config.json`` that no trainer wrote is refused too, untouched. Returns whether a failed start was taken
        over."""
        if self.path.exists() and not self.path.is_dir():
            raise FileExistsError(f"{self.path}: is a file, not a {what} folder; choose another --out")
        if self.has_checkpoint():
            raise FileExistsError(self.holds_run_message(what))
        if not self.exists():
            return False
        try:
            self.kind()
        except CheckpointError as e:
            raise FileExistsError(f"{self.path}: holds a config.json that is not a run's ({e}); choose another "
                                  f"--out") from None
        self.discard_start(extra)
        return True

    def discard_start(self, extra: Iterable[str] = ()) -> None:
        """Remove what a trainer wrote before its first checkpoint (:data:`STARTED`, plus ``extra`` names of the
        trainer's own); anything else in the folder is left. Refused (``CheckpointError``) once a checkpoint
        exists: a run's checkpoints are never removed here."""
        if self.has_checkpoint():
            raise CheckpointError(f"{self.path}: holds a checkpoint; refusing to discard the run")
        for name in (*STARTED, *extra):
            p = self.path / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()

    def read_config(self) -> dict[str, Any]:
        """``config.json`` as a dict; a missing or corrupt file raises :class:`CheckpointError` naming it."""
        if self.path.exists() and not self.path.is_dir():
            raise CheckpointError(f"{self.path}: not a run directory (it is a file)")
        if not self.config_path.is_file():
            raise CheckpointError(f"{self.config_path}: not a run (no config.json)")
        try:
            raw = json.loads(self.config_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CheckpointError(f"{self.config_path}: unreadable run config ({e})") from e
        if not isinstance(raw, dict):
            raise CheckpointError(f"{self.config_path}: expected a JSON object, got {type(raw).__name__}")
        return raw

    def write_config(self, kind: str, config: dict[str, Any]) -> None:
        """Write ``config.json`` (atomically) with the run's ``kind``."""
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.config_path, {"kind": kind, **config})

    def kind(self) -> str:
        """Which trainer wrote the run: ``ppo``, ``distill`` or ``vla`` (runs written before the field existed are
        recognised by their config's shape)."""
        raw = self.read_config()
        if "kind" in raw:
            return str(raw["kind"])
        if "ppo" in raw:
            return "ppo"
        if "student" in raw and "data" in raw:
            return "distill"
        raise CheckpointError(f"{self.config_path}: cannot tell which trainer wrote this run (no 'kind' field)")

    def holds_run_message(self, what: str = "run") -> str:
        """What a new run of ``what`` (``"VLA run"``, say) into this folder, which holds a run, says: the run it holds
        as its ``config.json`` records it (its ``kind``), and either ``--resume`` (a run of the same kind) or another
        ``--out``."""
        try:
            found = self.kind()
        except CheckpointError:
            return (f"{self.path} already holds checkpoints (in {self.checkpoints_dir}) but no readable run "
                    f"config.json; choose another --out")
        held = kind_name(found)
        if what == "run" or held in (f"a {what}", f"an {what}"):
            return f"{self.path} already holds {held}; pass --resume to continue it or choose another --out"
        return (f"{self.path} already holds {held} (kind '{found}' in {self.config_path}), not a {what}; choose "
                f"another --out")

    def require_kind(self, kind: str, what: str) -> dict[str, Any]:
        """The config of a run of ``kind``; any other run raises a :class:`CheckpointError` saying what it is."""
        found = self.kind()
        if found != kind:
            raise CheckpointError(f"{self.path}: not {what} (it is a '{found}' run)")
        raw = self.read_config()
        raw.pop("kind", None)
        return raw

    # ---- robots ----------------------------------------------------------------------------
    def store_robots(self, files: Iterable[str | os.PathLike]) -> list[str]:
        """Copy robot MJCF files into ``RUN/robots/`` and return the paths to record in ``config.json``:
        relative to the run (``robots/<name>.xml``), so they resolve wherever the run directory moves
        (:meth:`resolve_path`). Two files with one name get ``<name>-1.xml``...; a file that names other
        files (``file="..."``: meshes, includes) would not load from a copy and keeps its absolute path."""
        stored, used = [], set()
        for f in map(Path, files):
            data = f.read_bytes()
            if re.search(rb"\bfile\s*=", data):
                stored.append(str(f.resolve()))
                continue
            name, k = f.name, 0
            while name in used:
                k += 1
                name = f"{f.stem}-{k}{f.suffix}"
            used.add(name)
            dst = self.robots_dir / name
            if not (dst.is_file() and dst.read_bytes() == data):
                atomic_write_bytes(dst, data)
            stored.append(f"{ROBOTS}/{name}")
        return stored

    def resolve_path(self, path: str) -> str:
        """A path recorded in ``config.json``: relative to the run when the run holds it (``robots/...``),
        else as recorded (absolute, or relative to the working directory in runs written before robots
        were copied into the run)."""
        p = Path(path)
        if not p.is_absolute() and (self.path / p).exists():
            return str(self.path / p)
        return path

    # ---- checkpoints -----------------------------------------------------------------------
    def checkpoint_names(self) -> list[str]:
        """Names of the checkpoint directories, oldest first (names sort by step; set-aside ones excluded)."""
        if not self.checkpoints_dir.is_dir():
            return []
        return sorted(p.name for p in self.checkpoints_dir.iterdir() if p.is_dir() and not p.name.startswith("."))

    def set_aside_checkpoint(self, name: str) -> Path:
        """Move checkpoint ``name`` out of the way (to ``checkpoints/.set-aside-<name>``, numbered if taken)."""
        src = self.checkpoint_path(name)
        dst, k = self.checkpoints_dir / f"{SET_ASIDE}{name}", 0
        while dst.exists():
            k += 1
            dst = self.checkpoints_dir / f"{SET_ASIDE}{name}.{k}"
        os.replace(src, dst)
        return dst

    def set_aside_checkpoints_after(self, name: str) -> list[str]:
        """Before continuing from checkpoint ``name``: set aside every newer one (corrupt ones, or those of
        the branch not taken) and point ``last`` at ``name``. Returns the names set aside."""
        newer = [n for n in self.checkpoint_names() if n > name]
        for n in newer:
            self.set_aside_checkpoint(n)
        if newer:
            atomic_write_text(self.last_pointer, name + "\n")
        return newer

    def last_checkpoint(self) -> Path | None:
        """The newest good checkpoint (the ``last`` pointer), or None before the first one is written."""
        if not self.last_pointer.is_file():
            return None
        name = self.last_pointer.read_text().strip()
        ckpt = self.checkpoint_path(name)
        if not ckpt.is_dir():
            raise CheckpointError(f"{self.last_pointer}: points at '{name}', which does not exist")
        return ckpt

    def last_state(self) -> dict[str, Any] | None:
        """``state.json`` of the last checkpoint (step counters, ``done``), or None."""
        ckpt = self.last_checkpoint()
        if ckpt is None:
            return None
        try:
            return json.loads((ckpt / STATE).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise CheckpointError(f"{ckpt / STATE}: unreadable checkpoint state ({e})") from e

    def is_complete(self) -> bool:
        """True when the trainer finished the run's whole budget: its last checkpoint says ``done``."""
        state = self.last_state()
        return bool(state and state.get("done", False))

    # ---- metrics ---------------------------------------------------------------------------
    def append_metrics(self, row: dict[str, Any]) -> None:
        """Add one row to ``metrics.jsonl``."""
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def truncate_metrics(self, step: int, key: str = "iteration") -> int:
        """Drop the rows logged after ``step`` (``row[key] > step``), atomically: on resume from a checkpoint
        of ``step``, the rows of iterations after it were logged by the interrupted process and are logged
        again. Returns how many rows were dropped."""
        if not self.metrics_path.is_file():
            return 0
        lines = [line for line in self.metrics_path.read_text().splitlines() if line.strip()]
        rows = []
        for i, line in enumerate(lines):
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                if i < len(lines) - 1:  # only the last row can be cut short by the kill that interrupted the run
                    raise CheckpointError(f"{self.metrics_path}:{i + 1}: corrupt metrics row ({e})") from e
        keep = [r for r in rows if r.get(key, 0) <= step]
        if len(keep) != len(lines):
            atomic_write_text(self.metrics_path, "".join(json.dumps(r) + "\n" for r in keep))
        return len(lines) - len(keep)

    def read_metrics(self) -> list[dict[str, Any]]:
        """All rows of ``metrics.jsonl`` (empty list if there is none); a corrupt line names the file."""
        if not self.metrics_path.is_file():
            return []
        rows = []
        for i, line in enumerate(self.metrics_path.read_text().splitlines(), 1):
            if line.strip():
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise CheckpointError(f"{self.metrics_path}:{i}: corrupt metrics row ({e})") from e
        return rows
