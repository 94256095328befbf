"""Every field of every config dataclass has a docstring (CleanRL style), and the CLI flags come from them."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from pathlib import Path

import pytest

import hyperpolicy
from hyperpolicy.utils.config import field_docs

SRC = Path(hyperpolicy.__file__).parent


def config_classes() -> list[type]:
    """Every dataclass named ``*Config`` defined in the package."""
    found = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC.parent).with_suffix("")
        if rel.name == "__main__":
            continue
        module = importlib.import_module(".".join(rel.parts).removesuffix(".__init__"))
        found += [obj for obj in vars(module).values()
                  if inspect.isclass(obj) and dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__
                  and obj.__name__.endswith("Config")]
    return found


CLASSES = config_classes()


def test_the_package_has_its_configs():
    names = {c.__name__ for c in CLASSES}
    assert {"PPOConfig", "TrainConfig", "DistillConfig", "ModuMorphConfig", "HyperDistillConfig", "FlatConfig",
            "PDConfig", "DesignConfig"} <= names


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: f"{c.__module__}.{c.__name__}")
def test_every_config_field_has_a_docstring(cls):
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name, "").strip()]
    assert not missing, f"{cls.__module__}.{cls.__name__}: fields without a docstring: {missing}"
