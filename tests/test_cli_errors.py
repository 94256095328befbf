"""Mistakes a new user makes with eval/export end in one clear line naming the option or file, before any work."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from conftest import gym_asset
from hyperpolicy.cli import main

HOPPER = str(gym_asset("hopper"))
TINY = '{"d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32}'


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("errors") / "run"
    assert main(["train", "--policy", "modumorph", "--robots", HOPPER, "--total-steps", "32", "--num-envs", "2",
                 "--rollout-steps", "16", "--policy-config", TINY, "--task-config", '{"episode_length": 20}',
                 "--ppo-config", '{"minibatch_size": 16, "epochs": 1, "num_workers": 0}', "--out", str(out)]) == 0
    return out


def _fails(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


def test_eval_episodes_must_be_positive(ppo_run, capsys):
    err = _fails(["eval", "--run", str(ppo_run), "--robots", HOPPER, "--episodes", "0"], capsys)
    assert "argument --episodes: must be >= 1, got 0" in err and "num_envs" not in err


def test_eval_json_directory_is_refused_before_the_evaluation(ppo_run, tmp_path, capsys, monkeypatch):
    import hyperpolicy.rl.evaluate as evaluate

    def no_work(*a, **k):
        raise AssertionError("the evaluation ran")

    monkeypatch.setattr(evaluate, "evaluate_policy", no_work)
    assert main(["eval", "--run", str(ppo_run), "--robots", HOPPER, "--json", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"--json {tmp_path}: is a directory" in err and "Traceback" not in err


def test_eval_corrupt_config_names_the_file(ppo_run, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(ppo_run, broken)
    (broken / "config.json").write_text('{"policy": "modumorph", ')
    assert main(["eval", "--run", str(broken), "--robots", HOPPER]) == 2
    err = capsys.readouterr().err
    assert str(broken / "config.json") in err and "Traceback" not in err


def test_export_of_a_ppo_run_says_it_is_not_a_distillation_run(ppo_run, tmp_path, capsys):
    out = tmp_path / "spec.npz"
    assert main(["export", "--run", str(ppo_run), "--robot", HOPPER, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not a distillation run" in err and "'ppo' run" in err and "unknown config key" not in err
    assert not out.exists()


def test_eval_refuses_a_robot_without_motors(ppo_run, tmp_path, capsys):
    passive = tmp_path / "passive.xml"
    passive.write_text('<mujoco><worldbody><body name="torso"><freejoint/><geom type="sphere" size="0.1"/>'
                       '</body></worldbody></mujoco>')
    assert main(["eval", "--run", str(ppo_run), "--robots", str(passive)]) == 2
    err = capsys.readouterr().err
    assert str(passive) in err and "has no motors" in err


def test_eval_json_is_written_when_the_path_is_fine(ppo_run, tmp_path):
    out = tmp_path / "sub" / "eval.json"
    assert main(["eval", "--run", str(ppo_run), "--robots", HOPPER, "--episodes", "1", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["per_robot"]


def test_lora_export_of_a_ppo_run_says_what_kind_of_run_it_is(ppo_run, tmp_path, capsys):
    out = tmp_path / "adapter"
    assert main(["lora", "export", "--run", str(ppo_run), "--instruction", "open the door", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hyperpolicy lora: error: --run ")
    assert "a 'ppo' run (policy 'modumorph'), not a vla train run" in err[0] and "hyperlora" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("option,config,expect", [
    ("--policy-config", '{"hidden": "x"}', "--policy-config: field 'hidden' must be a list of ints, got \"x\""),
    ("--policy-config", '{"hidden": [64, "x"]}', "--policy-config: field 'hidden' must be a list of ints, got [64, "),
    ("--policy-config", '{"learn_std": "yes"}', "--policy-config: field 'learn_std' must be a bool, got \"yes\""),
    ("--policy-config", '{"init_std": "1"}', "--policy-config: field 'init_std' must be a number, got \"1\""),
    ("--ppo-config", '{"num_envs": "x"}', "--ppo-config: field 'num_envs' must be an int, got \"x\""),
    ("--ppo-config", '{"lr": "big"}', "--ppo-config: field 'lr' must be a number, got \"big\""),
    ("--task-config", '{"episode_length": "x"}', "--task-config: field 'episode_length' must be an int, got \"x\""),
    ("--task-config", '{"max_limbs": 12.5}', "--task-config: field 'max_limbs' must be an int, got 12.5"),
])
def test_train_json_config_options_are_type_checked(tmp_path, capsys, option, config, expect):
    """Issue 27: a wrong-typed value in any JSON option of ``train`` is an error naming the option and the field
    (not a TypeError traceback from a range check), before any run folder exists."""
    out = tmp_path / "run"
    assert main(["train", "--policy", "mlp", "--robots", HOPPER, "--total-steps", "32", option, config,
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hyperpolicy train: error: ") and expect in err[0], err
    assert "not supported between" not in err[0]
    assert not out.exists()


@pytest.mark.parametrize("cls,field,value,expect", [
    ("hyperpolicy.rl.config:PPOConfig", "num_envs", "x", "PPOConfig.num_envs must be an int, got 'x'"),
    ("hyperpolicy.envs.locomotion.tasks:FlatConfig", "max_limbs", 12.5, "FlatConfig.max_limbs must be an int"),
    ("hyperpolicy.distill.config:DistillConfig", "batch_size", "x", "DistillConfig.batch_size must be an int"),
    ("hyperpolicy.distill.adapt:AdaptConfig", "steps", "x", "AdaptConfig.steps must be an int"),
    ("hyperpolicy.distill.pd:PDConfig", "seed", "0", "PDConfig.seed must be an int"),
])
def test_trainer_configs_check_their_field_types(cls, field, value, expect):
    """Issue 27: every trainer config checks its field types in ``__post_init__`` (library callers too)."""
    import importlib

    module, name = cls.split(":")
    klass = getattr(importlib.import_module(module), name)
    kw = {"data": "D"} if name == "DistillConfig" else {}
    with pytest.raises(ValueError, match=re.escape(expect)):
        klass(**{**kw, field: value})


def test_eval_names_a_mistyped_field_of_the_runs_policy_config(ppo_run, tmp_path, capsys):
    broken = tmp_path / "typed"
    shutil.copytree(ppo_run, broken)
    config = json.loads((broken / "config.json").read_text())
    config["policy_config"]["d_model"] = "x"
    (broken / "config.json").write_text(json.dumps(config))
    assert main(["eval", "--run", str(broken), "--robots", HOPPER, "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "ModuMorphConfig.d_model must be an int, got 'x'" in err and "Traceback" not in err, err


@pytest.mark.parametrize("command", ["robots info", "eval"])
def test_a_closed_stdout_pipe_ends_quietly(ppo_run, command):
    """``hyperpolicy robots info DIR | head -1``: the reader is gone before the output; no BrokenPipeError."""
    import os
    import subprocess
    import sys

    argv = {"robots info": ["robots", "info", HOPPER],
            "eval": ["eval", "--run", str(ppo_run), "--robots", HOPPER, "--episodes", "1"]}[command]
    read, write = os.pipe()
    os.close(read)  # every write to the pipe now fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "hyperpolicy", *argv], stdout=write, stderr=subprocess.PIPE,
                              text=True, timeout=300)
    finally:
        os.close(write)
    assert proc.returncode == 1 and proc.stderr == "", proc.stderr


@pytest.mark.parametrize("argv,what", [
    (["experts", "train", "--robots", HOPPER], "an experts folder"),
    (["quickstart"], "a quickstart work folder"),
    (["train", "--policy", "mlp", "--robots", HOPPER, "--total-steps", "32"], "a PPO run folder"),
    (["distill", "--data", "D", "--student", "multi_robot_mlp"], "a distillation run folder"),
])
def test_commands_that_write_a_folder_refuse_an_out_that_is_a_file(tmp_path, capsys, argv, what):
    """Issue 27: an --out that names an existing file is refused before any work, naming it (never a raw
    NotADirectoryError or FileExistsError), and the file is kept."""
    afile = tmp_path / "afile"
    afile.write_text("keep")
    assert main([*argv, "--out", str(afile)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{afile}: is a file, not {what}; choose another --out" in err[0], err
    assert afile.read_text() == "keep"


def test_experts_train_refuses_an_out_in_a_dataset(tmp_path, capsys):
    ds = tmp_path / "ds"
    (ds / "meta").mkdir(parents=True)
    (ds / "meta" / "info.json").write_text("{}")
    assert main(["experts", "train", "--robots", HOPPER, "--out", str(ds / "experts")]) == 2
    err = capsys.readouterr().err
    assert "lies inside" in err and "a demonstration dataset" in err and not (ds / "experts").exists()
