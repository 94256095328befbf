"""Classes of bad input on the VLA paths (issue 27): a run finds its dataset from any working directory, outputs
are not overwritten or mixed into a dataset in silence, and a run's ``config.json`` that no longer fits its
weights (a string where a number belongs, a changed architecture field) is named, field included."""

from __future__ import annotations

import json

import pytest

from hyperpolicy.cli import main
from hyperpolicy.runs import CheckpointError, RunDir
from hyperpolicy.vla.train import load_vla_run

from .vla_data import TINY, write_dataset


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("vla_bad") / "demos")


def _train_argv(data, out, *extra):
    return ["vla", "train", "--policy", "base", "--data", str(data), "--out", str(out), "--steps", "2",
            "--batch-size", "4", "--progress", "off", "--policy-config", json.dumps(TINY["base"]), *extra]


def _cli_fails(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


def _edit_config(run, fn):
    path = RunDir(run).config_path
    raw = json.loads(path.read_text())
    fn(raw)
    path.write_text(json.dumps(raw))


def test_a_run_resumes_from_another_working_directory(data, tmp_path, monkeypatch, capsys):
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    work.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(data.parent)
    assert main(_train_argv(data.name, work / "run")) == 0  # --data as typed: relative
    assert RunDir(work / "run").read_config()["data"] == str(data.resolve())  # stored absolute
    monkeypatch.chdir(elsewhere)
    assert main(["vla", "train", "--out", str(work / "run"), "--resume", "--steps", "3"]) == 0
    assert RunDir(work / "run").last_state()["step"] == 3

    # a run of an older version stored the path as typed: named, and --data tells where the dataset is
    _edit_config(work / "run", lambda c: c.update(data=data.name))
    err = _cli_fails(["vla", "train", "--out", str(work / "run"), "--resume", "--steps", "4"], capsys)
    assert f"{work / 'run' / 'config.json'}: data: '{data.name}' holds no dataset" in err
    err = _cli_fails(["vla", "train", "--out", str(work / "run"), "--resume", "--data", str(elsewhere)], capsys)
    assert f"--data {elsewhere}: holds no dataset" in err
    assert main(["vla", "train", "--out", str(work / "run"), "--resume", "--steps", "4", "--data", str(data)]) == 0
    assert RunDir(work / "run").read_config()["data"] == str(data.resolve())
    other = tmp_path / "other"
    other.mkdir()
    (other / "meta").mkdir()
    (other / "meta/info.json").write_text("{}")
    err = _cli_fails(["vla", "train", "--out", str(work / "run"), "--resume", "--data", str(other)], capsys)
    assert "conflicts with the run's config (data = " in err  # the run's own dataset is still there


def test_a_run_is_not_written_into_a_dataset(data, capsys):
    before = sorted(p.relative_to(data) for p in data.rglob("*"))
    for out in (data, data / "runs" / "r1"):
        err = _cli_fails(_train_argv(data, out), capsys)
        assert f"--out {out}: " in err and "a demonstration dataset (it holds meta/info.json)" in err
    assert sorted(p.relative_to(data) for p in data.rglob("*")) == before


def test_export_refuses_an_existing_out_without_force(tmp_path, capsys):
    out = tmp_path / "spec.onnx"
    out.write_bytes(b"an earlier specialist")
    err = _cli_fails(["vla", "export", "--run", str(tmp_path / "no_run"), "--instruction", "reach", "--image",
                      str(tmp_path / "x.png"), "--out", str(out)], capsys)
    assert f"--out {out}: exists; pass --force to replace it" in err
    assert out.read_bytes() == b"an earlier specialist"
    err = _cli_fails(["vla", "export", "--run", str(tmp_path / "no_run"), "--instruction", "reach", "--image",
                      str(tmp_path / "x.png"), "--out", str(out), "--force"], capsys)
    assert "holds no run" in err  # --force goes on to the export (which then needs a run)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("vla_bad_run") / "run"
    assert main(_train_argv(data, out)) == 0
    return out


@pytest.mark.parametrize("edit, text", [
    (lambda pc: pc.update(head_dim="16"), "BaseConfig.head_dim must be an int, got '16'"),
    (lambda pc: pc.update(cnn_channels=[8, "16"]), "BaseConfig.cnn_channels must be a list of ints"),
    (lambda pc: pc.update(chunk_size=None), "BaseConfig.chunk_size must be an int, got None"),
])
def test_a_string_where_a_number_belongs_in_the_policy_config_is_named(run, tmp_path, edit, text, capsys):
    import shutil

    bad = shutil.copytree(run, tmp_path / "run")
    _edit_config(bad, lambda c: edit(c["policy_config"]))
    with pytest.raises(CheckpointError, match=text):
        load_vla_run(bad)
    for argv in (["vla", "train", "--out", str(bad), "--resume", "--steps", "3"],
                 ["vla", "eval", "--run", str(bad), "--tasks", "reach-v3", "--episodes-per-task", "1"]):
        assert text in _cli_fails(argv, capsys)


def test_a_changed_architecture_field_is_named_not_a_size_mismatch(run, tmp_path, capsys):
    import shutil

    bad = shutil.copytree(run, tmp_path / "run")
    _edit_config(bad, lambda c: c["policy_config"].update(head_dim=24))
    with pytest.raises(CheckpointError, match=r"saved vs \[24\] built.*head_dim = 24") as err:
        load_vla_run(bad)
    assert "size mismatch" not in str(err.value)
    err = _cli_fails(["vla", "train", "--out", str(bad), "--resume", "--steps", "3"], capsys)
    assert "do not fit the BaseConfig of the run's config.json policy_config" in err and "head_dim = 24" in err


@pytest.mark.parametrize("given, named", [
    (["--text-noise", "nan"], "--text-noise: field 'text_noise'"),  # a policy flag (every policy has it)
    (["--aug-brightness", "inf"], "--aug-brightness: field 'aug_brightness'"),
    (["--vision-lr-scale=-inf"], "--vision-lr-scale: field 'vision_lr_scale'"),
    (["--lr", "nan"], "--lr: field 'lr'"),  # a training flag
    (["--policy-config", '{"head_dim": 16, "text_noise": NaN}'], "--policy-config: field 'text_noise'"),
])
def test_a_non_finite_flag_is_named_as_itself_not_as_policy_overrides(data, tmp_path, given, named, capsys):
    out = tmp_path / "nf"
    argv = [*_train_argv(data, out)[:-2], *given] if given[0] == "--policy-config" else _train_argv(data, out, *given)
    err = _cli_fails(argv, capsys)
    assert f"{named} must be a finite number, got " in err and "policy_overrides" not in err
    assert not out.exists()
    # the library names the field inside policy_overrides
    from hyperpolicy.vla.train import VLATrainConfig

    with pytest.raises(ValueError, match=r"field 'policy_overrides\.text_noise' must be a finite number, got nan"):
        VLATrainConfig.from_dict({"data": str(data), "policy_overrides": {"text_noise": float("nan")}})


def test_a_non_finite_flag_on_resume_is_named(run, capsys):
    before = RunDir(run).config_path.read_text()
    err = _cli_fails(["vla", "train", "--out", str(run), "--resume", "--text-noise", "nan"], capsys)
    assert "--text-noise: field 'text_noise' must be a finite number, got nan" in err
    assert RunDir(run).config_path.read_text() == before


def test_a_run_of_another_kind_is_named_by_its_recorded_kind(data, run, tmp_path, capsys):
    """``--out`` holding another trainer's run: the message names what it holds (its recorded kind), not the
    kind of run the command writes."""
    from hyperpolicy.runs.lock import training_run

    ppo = tmp_path / "hx"
    (ppo / "checkpoints" / "iter_000001").mkdir(parents=True)
    (ppo / "checkpoints" / "last").write_text("iter_000001\n")
    RunDir(ppo).write_config("ppo", {"policy": "mlp"})
    def files():
        return sorted(p.name for p in ppo.rglob("*") if not p.name.startswith(".lock"))

    before = files()
    err = _cli_fails(_train_argv(data, ppo), capsys)
    assert f"{ppo} already holds a PPO run (kind 'ppo' in {ppo / 'config.json'}), not a VLA run" in err
    assert "--resume" not in err
    err = _cli_fails(["vla", "train", "--out", str(ppo), "--resume"], capsys)
    assert "not a VLA run (it is a 'ppo' run)" in err
    for what, held in (("distillation run", "a PPO run"), ("PPO run", "a PPO run")):
        with pytest.raises(FileExistsError) as e, training_run(ppo, what, resume=False):
            pass
        assert f"already holds {held}" in str(e.value)
        assert ("pass --resume" in str(e.value)) == (what == "PPO run")
    with pytest.raises(FileExistsError, match="already holds a VLA run .*kind 'vla'.*not a distillation run"), \
            training_run(run, "distillation run", resume=False):
        pass
    # the run's own kind: --resume is the way on
    err = _cli_fails(_train_argv(data, run), capsys)
    assert f"{run} already holds a VLA run; pass --resume to continue it" in err
    assert files() == before
