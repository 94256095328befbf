"""Fixtures of the VLA tests: a tiny random text encoder folder and the TextEncoder loaded from it."""

from __future__ import annotations

from pathlib import Path

import pytest

from .tiny_models import make_tiny_bert


@pytest.fixture(scope="session")
def tiny_text_dir(tmp_path_factory) -> Path:
    """A tiny random BERT-like text encoder folder (16-d tokens)."""
    return make_tiny_bert(tmp_path_factory.mktemp("tiny_bert"))


@pytest.fixture(scope="session")
def tiny_text(tiny_text_dir):
    from hyperpolicy.vla.encoders import TextEncoder

    return TextEncoder(str(tiny_text_dir))
