"""Shared fixtures: where the real robots live.

The 100 UNIMAL training robots are real data kept outside the repository (``../shared/unimal/train``
next to the checkout, or ``$HYPERPOLICY_UNIMAL_DIR``); Gymnasium ships its MuJoCo assets.
"""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium
import pytest

REPO = Path(__file__).resolve().parents[1]
GYM_ASSETS = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets"
GYM_ROBOTS = ("ant", "half_cheetah", "hopper", "walker2d_v5", "humanoid", "swimmer")


def find_unimal_dir() -> Path | None:
    candidates = [os.environ.get("HYPERPOLICY_UNIMAL_DIR"), REPO.parent / "shared" / "unimal" / "train",
                  "/work/shared/unimal/train"]
    for c in candidates:
        if c and (Path(c) / "xml").is_dir():
            return Path(c)
    return None


def unimal_xml_files() -> list[str]:
    """The UNIMAL robot files, for module-level constants (skips the module, with the reason, if absent)."""
    d = find_unimal_dir()
    if d is None:
        pytest.skip("UNIMAL robots not found: set HYPERPOLICY_UNIMAL_DIR to a folder with xml/ and metadata/",
                    allow_module_level=True)
    return sorted(str(f) for f in (d / "xml").glob("*.xml"))


@pytest.fixture(scope="session")
def unimal_dir() -> Path:
    d = find_unimal_dir()
    if d is None:
        pytest.skip("UNIMAL robots not found: set HYPERPOLICY_UNIMAL_DIR to a folder with xml/ and metadata/")
    return d


@pytest.fixture(scope="session")
def unimal_files(unimal_dir) -> list[Path]:
    files = sorted((unimal_dir / "xml").glob("*.xml"))
    assert len(files) == 100, f"expected the 100 UNIMAL training robots in {unimal_dir}, found {len(files)}"
    return files


def gym_asset(name: str) -> Path:
    return GYM_ASSETS / f"{name}.xml"
