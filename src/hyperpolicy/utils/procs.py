"""Worker processes that end with their parent.

A pool worker busy with a long job (a training run of ``bench modumorph --jobs N``) does not notice that its
parent was killed: it would finish its run, minutes or hours later, on cores that are no longer anyone's. On Linux
:func:`die_with_parent`, given as the pool's ``initializer``, asks the kernel to send the worker SIGTERM when the
parent dies (``prctl(PR_SET_PDEATHSIG)``), SIGKILL included; elsewhere it does nothing.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> bool:
    """Make this process receive SIGTERM when its parent ends. ``parent_pid``: the parent's pid as the parent saw
    it (if the parent died before this call the worker exits at once). True where the kernel supports it."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent_pid:  # the parent died between fork/spawn and the prctl call
        os._exit(1)
    return ok
