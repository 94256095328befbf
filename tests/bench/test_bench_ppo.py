"""``hyperpolicy bench ppo`` at a tiny budget: what it writes, how it reuses runs, how it fails."""

from __future__ import annotations

import json
import sys

import pytest

from conftest import generated_robot_files
from hyperpolicy.cli import main

pytest.importorskip("stable_baselines3", reason="Stable-Baselines3 (the .[bench] extra) is not installed")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench_ppo")
    robot = generated_robot_files()[0]
    argv = ["bench", "ppo", "--robots", robot, "--seeds", "1", "--steps", "2048", "--episodes", "2",
            "--episode-length", "40", "--work", str(tmp / "work"), "--json", str(tmp / "out.json"),
            "--docs", str(tmp / "docs")]
    assert main(argv) == 0
    return tmp, argv, json.loads((tmp / "out.json").read_text())


def test_it_writes_json_markdown_and_plot_with_ratios_from_the_numbers(bench):
    tmp, _, payload = bench
    (name, r), = payload["robots"].items()
    seed = r["seeds"]["0"]
    ours, sb3 = seed["ours"], seed["sb3"]
    assert ours["steps"] == sb3["steps"] == 2048
    assert sb3["settings"]["n_epochs"] == ours["epochs"] == payload["settings"]["epochs"]
    for side in (ours, sb3):
        assert side["length"] <= 40 and side["train_s"] > 0
        assert side["steps_per_s"] == pytest.approx(side["steps"] / side["train_s"])
        assert side["curve"], "episodes of 40 steps end within one rollout of 128 steps"
    m = r["summary"]
    assert m["ours_return"][0] == ours["return"] and m["sb3_return"][0] == sb3["return"]
    assert m["return_ratio"] == pytest.approx(ours["return"] / sb3["return"])
    assert m["steps_per_s_ratio"] == pytest.approx(ours["steps_per_s"] / sb3["steps_per_s"])
    md = (tmp / "docs" / "ppo_vs_sb3.md").read_text()
    assert f"| {m['return_ratio']:.2f} |" in md and f"| {m['steps_per_s_ratio']:.2f} |" in md
    assert payload["command"].startswith("hyperpolicy bench ppo --robots") and payload["command"] in md
    assert (tmp / "docs" / "ppo_vs_sb3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp / "docs" / "ppo_vs_sb3.json").read_text()) == payload


def test_a_second_run_reuses_both_sides(bench, capsys):
    tmp, argv, payload = bench
    capsys.readouterr()
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "already trained" in out and "SB3 run already done, reusing it" in out
    again = json.loads((tmp / "out.json").read_text())
    for name, r in again["robots"].items():
        assert r["summary"] == payload["robots"][name]["summary"]
        for seed, sides in r["seeds"].items():
            for side, res in sides.items():
                first = payload["robots"][name]["seeds"][seed][side]
                assert (first["reused"], res["reused"]) == (False, True)
                assert {**res, "reused": False} == first
    assert "2 of the 2 runs were finished by an earlier invocation" in (tmp / "docs" / "ppo_vs_sb3.md").read_text()


def test_without_stable_baselines3_it_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import raises ImportError
    assert main(["bench", "ppo", "--json", str(tmp_path / "o.json"), "--work", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert "Stable-Baselines3" in err and '.[bench]' in err and "Traceback" not in err
    assert not (tmp_path / "o.json").exists() and not (tmp_path / "w").exists()


@pytest.mark.parametrize(("extra", "match"), [(["--robots", "nope"], "--robots: 'nope' is neither"),
                                              (["--steps", "100"], "--steps >= 2048"),
                                              (["--policy-config", "[1]"], "--policy-config: expected a JSON object"),
                                              (["--policy-config", '{"activation": "gelu"}'],
                                               "MLPConfig.activation must be one of")])
def test_bad_options_fail_before_training_with_a_clear_message(tmp_path, capsys, extra, match):
    argv = ["bench", "ppo", "--robots", generated_robot_files()[0], "--json", str(tmp_path / "o.json"),
            "--work", str(tmp_path / "w"), *extra]
    assert main(argv) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists() and not (tmp_path / "w" / "runs").exists()
