"""Dataset exceptions."""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset (or an input file being imported) does not match the expected format.

    The message names the file and the field, and what was expected.
    """
