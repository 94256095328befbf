"""The top-level ``hyperpolicy`` parser: --version, and command groups that list every subcommand they register."""

from __future__ import annotations

import argparse
import re
from importlib.metadata import version

import pytest

from hyperpolicy.cli import SUBCOMMANDS, _list_subcommands, build_parser, main


def _rows(parser: argparse.ArgumentParser):
    """(COMMAND rows of --help by name, registered sub-parsers by name) of ``parser``."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {row.dest: row for row in sub._choices_actions}, sub.choices


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"hyperpolicy {version('hyperpolicy')}"


def test_group_help_lists_every_subcommand():
    rows, choices = _rows(build_parser())
    for group in ("robots", "bench"):
        _, subs = _rows(choices[group])
        listed = rows[group].help.split(": ", 1)[1]
        assert listed.split(", ") == list(subs), f"'{group}' help lists {listed}, registered {list(subs)}"
    assert {"check", "render"} <= set(rows["robots"].help.split(": ", 1)[1].split(", "))
    assert not any(SUBCOMMANDS in (row.help or "") for row in rows.values())


def test_placeholder_on_a_command_without_subcommands_is_refused():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("plain", help=f"lists {SUBCOMMANDS}")
    with pytest.raises(AssertionError, match="'plain' help names"):
        _list_subcommands(sub)


def test_robots_info_prints_pairs_readably(tmp_path, capsys):
    from hyperpolicy.morphology import to_mjcf
    from hyperpolicy.morphology.design import generate_robots, symmetric_groups

    robot = next(r for r in generate_robots(20, seed=0) if any(len(g) == 2 for g in symmetric_groups(r)))
    f = tmp_path / "r.xml"
    f.write_text(to_mjcf(robot))
    assert main(["robots", "info", str(f)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("symmetric pairs: "))
    pairs = re.findall(r"\(([^,()]+), ([^,()]+)\)", line)
    expected = [tuple(robot.limbs[i].name for i in g) for g in symmetric_groups(robot) if len(g) == 2]
    assert pairs == expected and line == "symmetric pairs: " + ", ".join(f"({a}, {b})" for a, b in expected)
