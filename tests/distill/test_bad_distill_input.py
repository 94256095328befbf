"""Issue 27, bad input of the HyperDistill commands: paths stored resolved (a resume from another folder), an
``--out`` that names a file or a dataset, an existing export file, wrong-typed JSON and a changed architecture
field; each is one error line naming the option, field or file, and nothing is written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hyperpolicy.cli import main


def fails(argv, capsys) -> str:
    """Run the CLI, which must fail with one error line and no traceback; returns stderr."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"hyperpolicy {argv[0]}: error: " in err, err
    return err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".lock")}


def distill_argv(data, out, *extra) -> list[str]:
    return ["distill", "--data", str(data), "--student", "multi_robot_mlp", "--epochs", "1", "--batch-size", "32",
            "--student-config", '{"hidden": [16]}', "--progress", "off", "--out", str(out), *extra]


def test_distill_stores_its_paths_resolved_and_resumes_from_another_folder(data_dir, robots, tmp_path, capsys,
                                                                           monkeypatch):
    shutil.copytree(data_dir, tmp_path / "D")
    shutil.copy(robots[0], tmp_path / "r1.xml")
    monkeypatch.chdir(tmp_path)
    assert main(distill_argv("D", "ST", "--eval-robots", "r1.xml", "--eval-episodes", "1")) == 0
    saved = json.loads((tmp_path / "ST" / "config.json").read_text())
    assert saved["data"] == str((tmp_path / "D").resolve())
    assert saved["eval_robots"] == [str((tmp_path / "r1.xml").resolve())]
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert main(["distill", "--out", "../ST", "--resume", "--progress", "off"]) == 0, \
        capsys.readouterr().err
    assert json.loads((tmp_path / "ST" / "config.json").read_text())["data"] == saved["data"]


def test_a_resume_of_a_run_that_stored_a_relative_data_path_names_the_field(student_dir, tmp_path, capsys,
                                                                            monkeypatch):
    copy = tmp_path / "old"
    shutil.copytree(student_dir, copy, ignore=shutil.ignore_patterns(".lock*"))
    config = json.loads((copy / "config.json").read_text())
    config["data"] = "d"  # as older versions stored a --data typed relative
    (copy / "config.json").write_text(json.dumps(config))
    before = snapshot(copy)
    monkeypatch.chdir(tmp_path)
    err = fails(["distill", "--out", str(copy), "--resume", "--progress", "off"], capsys)
    assert "config.json: data: 'd' holds no distillation dataset (a relative path" in err, err
    assert snapshot(copy) == before


def test_distill_refuses_an_out_that_is_its_dataset(data_dir, capsys):
    before = snapshot(data_dir)
    err = fails(distill_argv(data_dir, data_dir), capsys)
    assert f"--out {data_dir}: is a distillation dataset" in err
    err = fails(distill_argv(data_dir, data_dir / "run"), capsys)
    assert "lies inside" in err and "a distillation dataset" in err
    assert snapshot(data_dir) == before


def test_distill_json_config_is_type_checked(data_dir, tmp_path, capsys):
    out = tmp_path / "hx9"
    err = fails(distill_argv(data_dir, out, "--config", '{"batch_size": "x"}'), capsys)
    assert "--config: field 'batch_size' must be an int, got \"x\"" in err, err
    assert not out.exists()


def test_collect_and_adapt_refuse_an_out_that_is_a_file(teacher_dir, student_dir, robots, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    err = fails(["collect", "--teacher", str(teacher_dir), "--robots", robots[0], "--transitions-per-robot", "20",
                 "--out", str(afile)], capsys)
    assert f"{afile}: is a file, not a distillation dataset folder; choose another --out" in err, err
    err = fails(["adapt", "--run", str(student_dir), "--robot", robots[0], "--steps", "64", "--out", str(afile)],
                capsys)
    assert f"{afile}: is a file, not an adapt output folder; choose another --out" in err, err
    err = fails(["adapt", "--run", str(student_dir), "--robot", robots[0], "--steps", "64",
                 "--out", str(afile / "sub")], capsys)
    assert "its parent" in err and "is a file" in err
    assert afile.read_text() == "keep"


def test_collect_refuses_an_out_in_a_demonstration_dataset(teacher_dir, robots, tmp_path, capsys):
    ds = tmp_path / "demos"
    (ds / "meta").mkdir(parents=True)
    (ds / "meta" / "info.json").write_text("{}")
    err = fails(["collect", "--teacher", str(teacher_dir), "--robots", robots[0], "--transitions-per-robot", "20",
                 "--out", str(ds)], capsys)
    assert "is a demonstration dataset" in err
    assert sorted(p.name for p in ds.iterdir()) == ["meta"]


def test_export_refuses_an_existing_file_without_force(student_dir, robots, tmp_path, capsys):
    out = tmp_path / "sp.npz"
    out.write_text("keep")
    err = fails(["export", "--run", str(student_dir), "--robot", robots[0], "--out", str(out)], capsys)
    assert f"--out {out}: exists; pass --force to replace it" in err
    assert out.read_text() == "keep"
    assert main(["export", "--run", str(student_dir), "--robot", robots[0], "--out", str(out), "--force"]) == 0
    assert out.read_bytes()[:2] == b"PK"  # an npz archive


def test_pack_run_errors_name_the_command(student_dir, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    for argv in (["pack-run", "--run", str(student_dir), "--out", str(afile)],
                 ["pack-run", "--run", str(tmp_path / "nonexistrun"), "--out", str(tmp_path / "pk")]):
        err = fails(argv, capsys)
        assert err.startswith("hyperpolicy pack-run: error: ") and "None" not in err, err
    assert main(["pack-run", "--run", str(student_dir), "--out", str(tmp_path / "pk3"), "--command",
                 "hyperpolicy distill --data d"]) == 0  # --command is still the recorded training command
    assert "hyperpolicy distill --data d" in (tmp_path / "pk3" / "README.md").read_text()


@pytest.mark.parametrize("field", ["base_hidden", "embed_dim"])
def test_a_changed_architecture_field_of_a_student_is_named(student_dir, robots, tmp_path, capsys, field):
    copy = tmp_path / "copy"
    shutil.copytree(student_dir, copy, ignore=shutil.ignore_patterns(".lock*"))
    config = json.loads((copy / "config.json").read_text())
    config["policy_config"][field] = [48, 48] if field == "base_hidden" else 24
    (copy / "config.json").write_text(json.dumps(config))
    before = snapshot(copy)
    err = fails(["export", "--run", str(copy), "--robot", robots[0], "--out", str(tmp_path / "s.npz")], capsys)
    assert "config.json (field policy_config)" in err and field in err and "size mismatch" not in err, err
    err = fails(["distill", "--out", str(copy), "--resume", "--progress", "off"], capsys)
    assert "policy_config does not match" in err and field in err, err
    assert snapshot(copy) == before and not (tmp_path / "s.npz").exists()
