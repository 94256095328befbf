"""Errors of the VLA layer; each message names the folder or file and what was expected."""

from __future__ import annotations


class ModelFolderError(ValueError):
    """A pretrained-model folder (text or vision encoder) that is missing, incomplete or unreadable."""
