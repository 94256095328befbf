"""Shared fixtures: the robots the tests run on.

Most tests run on robots the repository makes itself: a small seeded robot set from the design-space
generator (``robot_set`` / ``robot_files``, or ``generated_robot_files()`` where a module needs the paths
at import time, e.g. for parametrisation) and Gymnasium's bundled MuJoCo assets (``gym_asset``).

Only tests about the real UNIMAL release need its files, kept outside the repository
(``../shared/unimal/train`` next to the checkout, or ``$HYPERPOLICY_UNIMAL_DIR``). They ask for the
``unimal_dir`` / ``unimal_files`` fixtures or carry ``requires_unimal``; without the files they skip,
and one line at the end of the run says how many did and why.

``one_torch_thread`` runs a test on one torch thread (modules of tiny-tensor tests ask for it).
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
from pathlib import Path

import gymnasium
import pytest

REPO = Path(__file__).resolve().parents[1]
GYM_ASSETS = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets"
GYM_ROBOTS = ("ant", "half_cheetah", "hopper", "walker2d_v5", "humanoid", "swimmer")

GENERATED_SEED = 1
GENERATED_COUNT = 6
UNIMAL_SKIP_REASON = ("the real UNIMAL robots are not here (looked at $HYPERPOLICY_UNIMAL_DIR and "
                      "../shared/unimal/train next to the checkout)")


def find_unimal_dir() -> Path | None:
    """The UNIMAL training robots (a folder with ``xml/``), or None when this checkout has none."""
    for c in (os.environ.get("HYPERPOLICY_UNIMAL_DIR"), REPO.parent / "shared" / "unimal" / "train"):
        if c and (Path(c) / "xml").is_dir():
            return Path(c)
    return None


requires_unimal = pytest.mark.skipif(find_unimal_dir() is None, reason=UNIMAL_SKIP_REASON)
"""Marks a test that reads the real UNIMAL files (module-level use: ``pytestmark = requires_unimal``)."""


def unimal_xml_files() -> list[str]:
    """The UNIMAL robot files ([] when absent: tests that use them also carry ``requires_unimal``)."""
    d = find_unimal_dir()
    return [] if d is None else sorted(str(f) for f in (d / "xml").glob("*.xml"))


@functools.cache
def generated_robot_set() -> Path:
    """A robot set of ``GENERATED_COUNT`` robots from the design space (seed ``GENERATED_SEED``), written once
    per test process into a temporary folder that is removed at exit."""
    from hyperpolicy.morphology.design import DesignConfig, generate_robots, write_robot_set

    tmp = Path(tempfile.mkdtemp(prefix="hyperpolicy-test-robots-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    robots = generate_robots(GENERATED_COUNT, seed=GENERATED_SEED)
    return write_robot_set(tmp / "gen", robots, config=DesignConfig().to_dict(), seed=GENERATED_SEED)


def generated_robot_files() -> list[str]:
    """The generated robots' XML files, sorted by name (``gen-0-0000`` ...)."""
    return sorted(str(f) for f in (generated_robot_set() / "xml").glob("*.xml"))


@pytest.fixture(scope="session")
def robot_set() -> Path:
    """The generated robot set (``xml/``, ``metadata/``, ``manifest.json``)."""
    return generated_robot_set()


@pytest.fixture(scope="session")
def robot_files(robot_set) -> list[str]:
    """The generated robots' XML paths, sorted by name."""
    return generated_robot_files()


@pytest.fixture(scope="session")
def unimal_dir() -> Path:
    d = find_unimal_dir()
    if d is None:
        pytest.skip(UNIMAL_SKIP_REASON)
    return d


@pytest.fixture(scope="session")
def unimal_files(unimal_dir) -> list[Path]:
    files = sorted((unimal_dir / "xml").glob("*.xml"))
    assert len(files) == 100, f"expected the 100 UNIMAL training robots in {unimal_dir}, found {len(files)}"
    return files


def gym_asset(name: str) -> Path:
    return GYM_ASSETS / f"{name}.xml"


@pytest.fixture
def one_torch_thread():
    """The test runs on one torch intra-op thread, the old count restored after (a module of tiny-tensor tests
    asks for it with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``)."""
    from hyperpolicy.utils.io import torch_threads

    with torch_threads(1):
        yield


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    return longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_terminal_summary(terminalreporter):
    """One line after the short summary: how many tests skipped because the real UNIMAL robots are absent."""
    result = yield
    skipped = [r for r in terminalreporter.stats.get("skipped", []) if UNIMAL_SKIP_REASON in _skip_reason(r)]
    if skipped:
        terminalreporter.write_line(f"{len(skipped)} tests skipped: {UNIMAL_SKIP_REASON}; every other test runs "
                                    "on generated and Gymnasium robots", yellow=True, bold=True)
    return result
