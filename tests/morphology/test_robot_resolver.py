"""One resolver serves every command's ``--robots``: a robot set, a folder of XMLs, or one file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hyperpolicy.cli import main
from hyperpolicy.morphology.design import RobotSetError, generate_robots, load_robots, robot_files, write_robot_set

SRC = Path(__file__).resolve().parents[2] / "src" / "hyperpolicy"


@pytest.fixture(scope="module")
def robot_set(tmp_path_factory):
    return write_robot_set(tmp_path_factory.mktemp("resolver") / "set", generate_robots(3, seed=2), seed=2)


def test_the_three_forms_name_the_same_files(robot_set, tmp_path):
    files = sorted(str(f) for f in (robot_set / "xml").glob("*.xml"))
    assert robot_files(robot_set) == files
    assert robot_files(robot_set / "xml") == files
    assert robot_files(files[1]) == [files[1]]
    loose = tmp_path / "loose"
    loose.mkdir()
    for f in files:
        shutil.copy(f, loose)
    assert [Path(f).name for f in robot_files(loose)] == [Path(f).name for f in files]
    # a set loads with its metadata; the loose copies load as the same robots
    with_meta, plain = load_robots(robot_set), load_robots(loose)
    assert [m.name for m in with_meta] == [m.name for m in plain]
    assert all(a == b for a, b in zip(with_meta, plain))
    assert all("symmetric_limbs" in m.metadata for m in with_meta)


def test_names_the_option_and_the_path(tmp_path):
    with pytest.raises(RobotSetError, match=f"--eval-robots {tmp_path / 'nope'}: no such file or directory"):
        robot_files(tmp_path / "nope", "--eval-robots")
    with pytest.raises(RobotSetError, match=f"--robots {tmp_path}: no robot MJCF files"):
        robot_files(tmp_path)


def test_bench_env_takes_a_robot_set(robot_set, tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "env", "--robots", str(robot_set), "--num-envs", "2", "--seconds", "0.1",
                 "--workers", "0", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["num_robots"] == 3


def test_robots_info_and_mutate_take_a_folder_of_xmls_or_a_file(robot_set, tmp_path, capsys):
    xml = robot_set / "xml"
    assert main(["robots", "info", str(xml)]) == 0
    assert "3 robots in" in capsys.readouterr().out
    one = next(xml.glob("*.xml"))
    assert main(["robots", "mutate", "--robots", str(one), "--k", "1", "--out", str(tmp_path / "m")]) == 0
    assert (tmp_path / "m" / "manifest.json").exists()


def test_no_command_resolves_robots_by_globbing():
    """The command modules leave listing a folder's *.xml files to the resolver."""
    commands = [*(SRC / "cli").glob("*.py"), SRC / "bench" / "env.py"]
    offenders = [p.name for p in commands if 'glob("*.xml")' in p.read_text() or "glob(os.path.join" in p.read_text()]
    assert offenders == []
