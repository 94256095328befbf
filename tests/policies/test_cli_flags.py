"""CLI flags are generated from the config dataclasses: help = field docstring, a flag sets its field."""

from __future__ import annotations

import json

import pytest

from conftest import gym_asset
from hyperpolicy.cli import CLIError, build_parser, main
from hyperpolicy.cli.distill import distill_config
from hyperpolicy.cli.train import train_config

ROBOT = str(gym_asset("hopper"))


def _train(*argv):
    return train_config(build_parser().parse_args(["train", "--robots", ROBOT, "--out", "unused", *argv]))


def _help(command, capsys) -> str:
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines


def test_help_shows_the_field_docstrings(capsys):
    text = _help("train", capsys)
    assert "--lr FLOAT Adam learning rate (peak, after warm-up)." in text  # PPOConfig.lr
    assert "--fa [on|off] Fixed attention from the morphology context. [--policy modumorph]" in text
    assert "--episode-length INT Control steps before truncation" in text  # the task config
    assert "--max-limbs" in text and "--state-dim" not in text  # the policy's env dimensions come from the env
    text = _help("distill", capsys)
    assert "--total-samples INT|none If set, train on exactly this many samples" in text
    assert "--lr FLOAT Adam learning rate. (default: 0.0003)" in text


def test_flags_set_their_fields():
    cfg = _train("--policy", "modumorph", "--lr", "1e-3", "--target-kl", "none", "--fa", "off", "--hn",
                 "--d-model", "32", "--episode-length", "20", "--num-workers", "0", "--cosine", "off")
    assert cfg.ppo.lr == 1e-3 and cfg.ppo.target_kl is None and cfg.ppo.num_workers == 0 and cfg.ppo.cosine is False
    assert cfg.policy_overrides == {"fa": False, "hn": True, "d_model": 32}
    assert cfg.task_overrides == {"episode_length": 20}
    assert cfg.ppo.epochs == 4  # the rest is the cpu PPO preset's
    cfg = _train("--policy", "mlp", "--hidden", "32", "32", "--task", "variable_terrain", "--track-x", "-4", "60")
    assert cfg.policy_overrides == {"hidden": (32, 32)} and cfg.task_overrides == {"track_x": (-4.0, 60.0)}
    assert cfg.ppo.target_kl is None  # an MLP-family trait, over the preset's 0.03
    assert _train("--policy", "modumorph").ppo.target_kl == 0.05  # the flat preset's KL stop
    # a flag wins over the JSON escape hatch, which still works for any field
    cfg = _train("--policy", "metamorph", "--ppo-config", '{"lr": 0.01, "epochs": 2}', "--lr", "0.02")
    assert cfg.ppo.lr == 0.02 and cfg.ppo.epochs == 2


def test_unknown_and_misplaced_keys_are_refused(capsys):
    with pytest.raises(ValueError, match=r"PPOConfig: unknown config key\(s\) \['epochz'\]"):
        _train("--policy", "mlp", "--ppo-config", '{"epochz": 1}')
    with pytest.raises(CLIError, match="--d-model applies to --policy metamorph, metamorph_star, modumorph only"):
        _train("--policy", "mlp", "--d-model", "8")
    with pytest.raises(CLIError, match="--track-x applies to --task variable_terrain only"):
        _train("--policy", "mlp", "--track-x", "0", "1")
    for bad in (["--epochz", "1"], ["--fa", "maybe"], ["--lr", "fast"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["train", "--policy", "modumorph", "--robots", ROBOT, "--out", "x", *bad])
    assert "expected on/off" in capsys.readouterr().err
    # through main: a clear message, exit code 2, no traceback
    assert main(["train", "--policy", "metamorph", "--robots", ROBOT, "--fa", "on", "--out", "x"]) == 2
    assert "--fa applies to --policy modumorph only" in capsys.readouterr().err


def test_distill_flags(tmp_path):
    parse = build_parser().parse_args
    base = ["distill", "--data", str(tmp_path), "--out", str(tmp_path / "run")]
    cfg = distill_config(parse([*base, "--total-samples", "4096", "--lr", "1e-3", "--eval-robots", ROBOT,
                                "--student-config", json.dumps({"encoder": "mlp"})]))
    assert cfg.total_samples == 4096 and cfg.lr == 1e-3 and cfg.eval_robots == (ROBOT,)
    assert cfg.student_overrides == {"encoder": "mlp"} and (cfg.epochs, cfg.batch_size) == (20, 1024)  # cpu preset
    cfg = distill_config(parse([*base, "--preset", "thesis", "--config", '{"epochs": 3}', "--batch-size", "64"]))
    assert (cfg.epochs, cfg.batch_size) == (3, 64)
    with pytest.raises(ValueError, match=r"unknown config key\(s\) \['bogus'\]"):
        distill_config(parse([*base, "--config", '{"bogus": 1}']))
