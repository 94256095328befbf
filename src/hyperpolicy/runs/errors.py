"""Errors every trainer and every loader of a run shares."""

from __future__ import annotations


class CheckpointError(ValueError):
    """A missing, truncated or inconsistent run or checkpoint; the message names the file."""


class TrainingDivergedError(RuntimeError):
    """A loss or gradient became NaN/Inf; the run stops and its last good checkpoint is kept."""
