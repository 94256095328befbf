"""CLI smoke test of ``hyperpolicy bench env`` with a tiny budget."""

from __future__ import annotations

import json
import os
import shutil

from hyperpolicy.cli import main


def test_bench_env_writes_json_markdown_and_plot(robot_files, tmp_path):
    robots = tmp_path / "robots"
    robots.mkdir()
    for p in robot_files[:2]:
        shutil.copy(p, robots)
    out = tmp_path / "bench.json"
    rc = main(
        [
            "bench",
            "env",
            "--task",
            "flat",
            "--robots",
            str(robots),
            "--num-envs",
            "2",
            "--seconds",
            "0.2",
            "--workers",
            "0",
            "--json",
            str(out),
            "--markdown",
            str(tmp_path / "b.md"),
            "--plot",
            str(tmp_path / "b.png"),
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())
    for key in ("env_steps_per_s", "raw_steps_per_s", "ratio", "machine", "date", "command"):
        assert key in res
    assert res["env_steps_per_s"] > 0 and res["raw_steps_per_s"] > 0
    assert res["ratio"] == res["env_steps_per_s"] / res["raw_steps_per_s"]
    assert set(res["tasks"]["flat"]["modes"]) == {"in_process"}
    assert "| flat | in_process" in (tmp_path / "b.md").read_text()
    assert os.path.getsize(tmp_path / "b.png") > 1000


def test_bench_env_reports_a_missing_robot_folder(tmp_path, capsys):
    rc = main(["bench", "env", "--robots", str(tmp_path), "--json", str(tmp_path / "x.json")])
    assert rc == 2
    assert "no *.xml robots" in capsys.readouterr().err
