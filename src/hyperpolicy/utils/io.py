"""Atomic file output and content hashing.

Every file hyperpolicy writes goes through these helpers, so an interrupted or failing command never
leaves a half-written output: data goes to a temporary file in the same directory, is flushed and
fsynced, then renamed over the destination (``os.replace`` is atomic on POSIX).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


class WriteError(OSError):
    """An output file could not be written (a full disk, a quota, a read-only folder); the message names the file
    and says why. Nothing of it is left: the temporary file is removed."""


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
"""The errnos of a full disk or an exceeded quota."""


def errno_of(e: BaseException) -> int | None:
    """The errno of a failed write: an ``OSError``'s, or the one that safetensors' ``SafetensorError`` (which is no
    OSError) quotes in its message ("... No space left on device (os error 28)"), else None."""
    if isinstance(e, OSError):
        return e.errno
    match = re.search(r"os error (\d+)", str(e))
    return int(match.group(1)) if match else None


def is_write_failure(e: BaseException) -> bool:
    """Whether ``e`` is a failed write of an output that :func:`writing` names: safetensors' ``SafetensorError``,
    or an ``OSError`` of a full disk, an exceeded quota or a read-only file system (other OS errors, such as a
    missing input, keep their own message, which names their file)."""
    if type(e).__name__ == "SafetensorError":
        return True
    return isinstance(e, OSError) and not isinstance(e, WriteError) and e.errno in (*DISK_FULL, errno.EROFS)


def write_error(path: str | os.PathLike, e: BaseException) -> WriteError:
    """A :class:`WriteError` naming ``path`` (the file meant to be written, not its temporary name) for the failed
    write ``e``: a full disk is said in so many words."""
    if isinstance(e, WriteError):
        return e
    code = errno_of(e)
    if code in DISK_FULL:
        why = f"the disk is full ({os.strerror(code)}); free some space"
    elif code is not None:
        why = os.strerror(code)
    else:
        why = str(e)
    err = WriteError(f"{os.fspath(path)}: cannot write it: {why}")
    err.errno = code  # (set after: str(err) stays the message alone, with no "[Errno n]")
    return err


@contextlib.contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """Turn a failed write inside the block (:func:`is_write_failure`: a full disk, safetensors' error) into a
    :class:`WriteError` naming ``path``; a :class:`WriteError` from a write inside that names its own file passes."""
    try:
        yield
    except Exception as e:
        if is_write_failure(e):
            raise write_error(path, e) from e
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` only if the block succeeds.

    Use it for writers that want a file name (``safetensors.save_file``, ``Image.save``, pyarrow).
    ``suffix`` keeps an extension for writers that infer the format from it. A failed write (a full disk:
    ``OSError`` ENOSPC, or safetensors' ``SafetensorError``) raises :class:`WriteError` naming ``path``.
    """
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
        os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp creates 0600; give the usual file mode
    try:
        with writing(path):
            yield tmp_path
            with open(tmp_path, "rb") as f:
                os.fsync(f.fileno())
            os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Build a directory under a temporary name and rename it onto ``path`` when the block succeeds.

    ``path`` must not exist yet (refusing to clobber is the caller's job); on failure nothing is left. A failed
    write in the block raises :class:`WriteError` naming ``path`` (a writer that names the file inside wraps its
    write in :func:`writing`).
    """
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp creates 0700
    try:
        with writing(path):
            yield tmp
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads. Rollouts on the batched env's worker processes use
    1: when the 2 cores are shared with another job, torch's spinning threads starve the env workers
    (teacher collection measured 113 vs 746 transitions/s; no difference on an idle machine, docs/design.md)."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def portable_path(path: str | os.PathLike) -> str:
    """``path`` as provenance text that names no machine: relative to the current folder (``../shared/...`` for a
    sibling), as given when it is already relative or lies on another drive."""
    p = os.fspath(path)
    if not os.path.isabs(p):
        return p
    try:
        return os.path.relpath(p)
    except ValueError:  # another drive (Windows)
        return p
