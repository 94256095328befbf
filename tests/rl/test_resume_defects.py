"""``train --resume`` and ``eval`` on runs as users leave them: conflicting flags, an extended budget, a
corrupt newest checkpoint, an explicit ``--checkpoint``, a run directory that moved, the shipped teacher."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from hyperpolicy.cli import main
from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.morphology.design.robotset import morphology_hash
from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.evaluate import evaluate_policy, load_run, load_train_config, pack_run
from hyperpolicy.rl.ppo import train
from hyperpolicy.runs import RunDir
from hyperpolicy.runs.checkpoint import load_checkpoint

BATCH = 2 * 16
TEACHER = Path(__file__).resolve().parents[2] / "src" / "hyperpolicy" / "assets" / "teacher_flat"


def quiet(_line: str) -> None:
    pass


def tiny(robots, iterations=2, **ppo) -> TrainConfig:
    base = dict(total_steps=iterations * BATCH, num_envs=2, rollout_steps=16, epochs=1, minibatch_size=16,
                num_workers=0, target_kl=None, checkpoint_every=1, warmup_iters=1, balance_warmup_iters=1)
    return TrainConfig(policy="mlp", task="flat", robots=tuple(robots), seed=0, policy_overrides={"hidden": (16,)},
                       task_overrides={"episode_length": 20}, ppo=PPOConfig(**{**base, **ppo}))


@pytest.fixture
def robot(robot_files, tmp_path) -> str:
    """A private copy of one generated robot (tests delete it to show the run no longer needs it)."""
    dst = tmp_path / "src_robots" / Path(robot_files[0]).name
    dst.parent.mkdir()
    shutil.copyfile(robot_files[0], dst)
    return str(dst)


def weights(run) -> dict[str, torch.Tensor]:
    return load_file(str(load_checkpoint(run, log=quiet)["path"] / "model.safetensors"))


def assert_same_weights(a, b):
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), f"{k} differs"


# ---- 1. flags with --resume -----------------------------------------------------------------
@pytest.mark.parametrize("flags, message", [
    (["--lr", "0.1"], "--lr 0.1 conflicts with the run's config (lr = 0.0003"),
    (["--policy", "metamorph"], '--policy "metamorph" conflicts with the run\'s config (policy = "mlp"'),
    (["--seed", "5"], "--seed 5 conflicts with the run's config (seed = 0"),
    (["--ppo-config", '{"epochs": 3}'], "--ppo-config '{\"epochs\": 3}' conflicts with the run's config (epochs = 1"),
    (["--hidden", "8"], "--hidden [8] conflicts with the run's config (hidden = [16]"),
    (["--episode-length", "30"], "--episode-length 30 conflicts with the run's config (episode_length = 20"),
    (["--ppo-preset", "cpu"], "--ppo-preset cannot be combined with --resume"),
])
def test_resume_refuses_a_flag_that_conflicts_with_the_run(flags, message, robot, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny([robot]), run, max_iterations=1, log=quiet)
    config_before = (run / "config.json").read_text()
    assert main(["train", "--out", str(run), "--resume", *flags]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert "Traceback" not in err
    assert (run / "config.json").read_text() == config_before
    assert load_checkpoint(run)["state"]["iteration"] == 1  # nothing trained


def test_resume_accepts_flags_equal_to_the_run(robot, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny([robot]), run, max_iterations=1, log=quiet)
    assert main(["train", "--out", str(run), "--resume", "--policy", "mlp", "--seed", "0", "--lr", "0.0003",
                 "--hidden", "16", "--episode-length", "20", "--robots", robot]) == 0
    assert load_checkpoint(run)["state"]["iteration"] == 2


def test_resume_refuses_other_robots(robot_files, robot, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny([robot]), run, max_iterations=1, log=quiet)
    assert main(["train", "--out", str(run), "--resume", "--robots", robot_files[1]]) == 2
    assert "conflicts with the run's training robots" in capsys.readouterr().err


def test_total_steps_extends_a_finished_run(robot, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny([robot], iterations=2), run, log=quiet)
    assert RunDir(run).is_complete()
    finished = weights(run)
    assert main(["train", "--out", str(run), "--resume", "--total-steps", str(BATCH)]) == 2  # below its progress
    assert "already trained 64 steps" in capsys.readouterr().err
    assert main(["train", "--out", str(run), "--resume", "--total-steps", "0"]) == 2
    assert "--total-steps 0: PPOConfig.total_steps must be positive" in capsys.readouterr().err
    assert RunDir(run).read_config()["ppo"]["total_steps"] == 2 * BATCH
    assert main(["train", "--out", str(run), "--resume", "--total-steps", str(4 * BATCH)]) == 0
    assert "budget is now 128 steps (4 iterations; it was 64)" in capsys.readouterr().out
    rd = RunDir(run)
    assert rd.is_complete() and rd.last_state()["iteration"] == 4
    assert rd.read_config()["ppo"]["total_steps"] == 4 * BATCH
    assert [r["iteration"] for r in rd.read_metrics()] == [1, 2, 3, 4]
    assert not all(torch.equal(finished[k], v) for k, v in weights(run).items())  # it trained on


# ---- 2. a corrupt newest checkpoint, --checkpoint --------------------------------------------
def corrupt(ckpt: Path) -> None:
    model = ckpt / "model.safetensors"
    model.write_bytes(model.read_bytes()[:100])


def test_a_corrupt_newest_checkpoint_falls_back_for_eval_and_resume(robot, tmp_path, capsys):
    straight = train(tiny([robot], iterations=3), tmp_path / "straight", log=quiet)
    run = train(tiny([robot], iterations=3), tmp_path / "run", log=quiet)
    corrupt(run / "checkpoints" / "iter_000003")
    assert main(["eval", "--run", str(run), "--robots", robot, "--episodes", "1", "--json",
                 str(tmp_path / "e.json")]) == 0
    err = capsys.readouterr().err
    assert "iter_000003/model.safetensors: content does not match" in err and "using checkpoint iter_000002" in err
    assert len([line for line in err.splitlines() if "iter_000003" in line]) == 1
    assert json.loads((tmp_path / "e.json").read_text())["iteration"] == 2
    lines = []
    train(tiny([robot], iterations=3), run, resume=True, log=lines.append)
    assert any("using checkpoint iter_000002" in line for line in lines)
    assert (run / "checkpoints" / ".set-aside-iter_000003").is_dir()  # kept for inspection
    assert [r["iteration"] for r in RunDir(run).read_metrics()] == [1, 2, 3]
    assert_same_weights(straight, run)


def test_every_checkpoint_corrupt_is_an_error_naming_the_newest(robot, tmp_path, capsys):
    run = train(tiny([robot], iterations=2), tmp_path / "run", log=quiet)
    for name in ("iter_000001", "iter_000002"):
        corrupt(run / "checkpoints" / name)
    assert main(["eval", "--run", str(run), "--robots", robot, "--episodes", "1"]) == 2
    assert "iter_000002/model.safetensors: content does not match" in capsys.readouterr().err


def test_checkpoint_picks_one_for_eval_and_resume(robot, tmp_path, capsys):
    straight = train(tiny([robot], iterations=3), tmp_path / "straight", log=quiet)
    run = train(tiny([robot], iterations=3), tmp_path / "run", log=quiet)
    assert main(["eval", "--run", str(run), "--robots", robot, "--episodes", "1", "--checkpoint", "iter_000001",
                 "--json", str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["iteration"] == 1
    assert main(["eval", "--run", str(run), "--robots", robot, "--checkpoint", "iter_000009"]) == 2
    assert "no such checkpoint (the run has: iter_000001, iter_000002, iter_000003)" in capsys.readouterr().err
    capsys.readouterr()
    assert main(["train", "--out", str(run), "--resume", "--checkpoint", "iter_000001"]) == 0
    out = capsys.readouterr().out
    assert "resumed" in out and "at iteration 1" in out and "set aside the newer checkpoint(s) iter_000002, " \
        "iter_000003" in out
    assert [r["iteration"] for r in RunDir(run).read_metrics()] == [1, 2, 3]
    assert_same_weights(straight, run)


# ---- 3. robots that resolve after the run moves ----------------------------------------------
def test_a_moved_run_still_finds_its_robots(robot, tmp_path):
    straight = train(tiny([robot], iterations=2), tmp_path / "straight", log=quiet)
    run = tmp_path / "run"
    train(tiny([robot], iterations=2), run, max_iterations=1, log=quiet)
    assert json.loads((run / "config.json").read_text())["robots"] == [f"robots/{Path(robot).name}"]
    assert (run / "robots" / Path(robot).name).read_bytes() == Path(robot).read_bytes()
    Path(robot).unlink()  # the original is gone, and the run moves
    moved = tmp_path / "elsewhere" / "run"
    moved.parent.mkdir()
    shutil.move(run, moved)
    assert main(["train", "--out", str(moved), "--resume"]) == 0
    assert_same_weights(straight, moved)
    loaded = load_run(moved)
    assert loaded.config.robots == (str(moved / "robots" / Path(robot).name),)
    assert evaluate_policy(loaded, list(loaded.config.robots))["mean_length"] > 0


def test_a_run_written_with_absolute_robot_paths_still_loads(robot, tmp_path):
    run = train(tiny([robot], iterations=1), tmp_path / "run", log=quiet)
    rd = RunDir(run)
    raw = rd.read_config()
    kind = raw.pop("kind")
    rd.write_config(kind, {**raw, "robots": [robot]})  # as runs were written before robots were copied
    shutil.rmtree(rd.robots_dir)
    assert load_train_config(rd)[0].robots == (robot,)
    assert load_run(run).config.robots == (robot,)


def test_pack_run_copies_the_robots_and_names_them_relative(robot, tmp_path):
    run = train(tiny([robot], iterations=1), tmp_path / "run", log=quiet)
    packed = pack_run(run, tmp_path / "packed")
    assert json.loads((packed / "config.json").read_text())["robots"] == [f"robots/{Path(robot).name}"]
    Path(robot).unlink()
    shutil.rmtree(run)
    shutil.move(packed, tmp_path / "moved")
    loaded = load_run(tmp_path / "moved")
    assert Path(loaded.config.robots[0]).read_bytes() == (tmp_path / "moved" / "robots" / Path(robot).name).read_bytes()


def teacher_copy(tmp_path) -> Path:
    copy = tmp_path / "teacher"  # a user's copy, somewhere else
    shutil.copytree(TEACHER, copy)
    return copy


def test_the_shipped_teacher_resolves_its_robots_and_resumes(tmp_path, capsys):
    summary = json.loads((TEACHER / "training_summary.json").read_text())
    cfg, _ = load_train_config(TEACHER)
    assert len(cfg.robots) == 12
    assert {Path(f).stem: morphology_hash(load_robot(f)) for f in cfg.robots} == summary["robots"]
    copy = teacher_copy(tmp_path)
    iteration = RunDir(copy).last_state()["iteration"]
    other = "2" if cfg.ppo.num_workers != 2 else "0"  # a value that differs from the run's
    assert main(["train", "--out", str(copy), "--resume", "--num-workers", other]) == 2
    assert f"--num-workers {other} conflicts" in capsys.readouterr().err
    # the finished run resumes: its whole setup (weights, normalisers, the 12 robots' env snapshot) loads
    # and no iteration is left to run; the slow test below trains one more
    assert main(["train", "--out", str(copy), "--resume"]) == 0
    out = capsys.readouterr().out
    assert "no optimizer state (a packed run); Adam starts afresh" in out
    assert f"resumed {copy} at iteration {iteration}" in out
    assert RunDir(copy).last_state()["iteration"] == iteration


@pytest.mark.slow
def test_the_shipped_teacher_trains_on_after_extending_its_budget(tmp_path, capsys):
    copy = teacher_copy(tmp_path)
    cfg, _ = load_train_config(copy)
    iteration = RunDir(copy).last_state()["iteration"]
    steps = (iteration + 1) * cfg.ppo.batch_size
    assert main(["train", "--out", str(copy), "--resume", "--total-steps", str(steps)]) == 0
    assert RunDir(copy).last_state()["iteration"] == iteration + 1
    assert RunDir(copy).read_metrics()[-1]["iteration"] == iteration + 1


def test_save_sets_aside_a_corrupt_checkpoint_of_the_same_name_and_refuses_an_intact_one(tmp_path):
    """What a trainer without its own set-aside step meets after a fallback (distillation's resume)."""
    from hyperpolicy.runs import save_checkpoint
    from hyperpolicy.runs.errors import CheckpointError

    model = torch.nn.Linear(2, 1)
    save_checkpoint(tmp_path, "epoch_00001", model, None, {}, {"epoch": 1})
    with pytest.raises(CheckpointError, match="already exists"):
        save_checkpoint(tmp_path, "epoch_00001", model, None, {}, {"epoch": 1})
    corrupt(tmp_path / "checkpoints" / "epoch_00001")
    save_checkpoint(tmp_path, "epoch_00001", model, None, {}, {"epoch": 1})
    assert load_checkpoint(tmp_path)["state"]["epoch"] == 1
    assert (tmp_path / "checkpoints" / ".set-aside-epoch_00001").is_dir()
    assert RunDir(tmp_path).checkpoint_names() == ["epoch_00001"]


def test_pack_run_of_an_unfinished_run_is_a_finished_teacher(robot, tmp_path):
    """A run still training (2 iterations planned, 1 done) packs as finished at that checkpoint: its budget is
    the steps done, the checkpoint is marked done (reused, not trained on), the source's budget is recorded."""
    cfg = tiny([robot], iterations=2)
    run = train(cfg, tmp_path / "run", log=quiet, max_iterations=1)
    assert not RunDir(run).is_complete()
    rows = RunDir(run).read_metrics()
    with open(RunDir(run).metrics_path, "a") as f:  # a run still training has logged past its newest checkpoint
        f.write(json.dumps({**rows[-1], "iteration": 2}) + "\n")
    packed = pack_run(run, tmp_path / "packed")
    assert RunDir(packed).is_complete()
    assert RunDir(packed).read_metrics() == rows  # the log up to the packed checkpoint
    saved, _ = load_train_config(packed)
    assert saved.ppo.total_steps == cfg.ppo.batch_size == RunDir(packed).last_state()["global_step"]
    assert json.loads((packed / "training_summary.json").read_text())["source_total_steps"] == cfg.ppo.total_steps


def test_pack_run_ships_held_out_robots_of_unseen_topology(robot, robot_files, tmp_path):
    from hyperpolicy.morphology.design import load_robot_set, topology_key
    from hyperpolicy.runs.errors import CheckpointError

    run = train(tiny([robot], iterations=1), tmp_path / "run", log=quiet)
    key = topology_key(load_robot(robot))
    unseen = [f for f in robot_files if topology_key(load_robot(f)) != key]
    seen = [f for f in robot_files[1:] if topology_key(load_robot(f)) == key] or [robot]
    packed = pack_run(run, tmp_path / "packed", heldout=unseen[0])
    assert [m.name for m in load_robot_set(packed / "heldout")] == [Path(unseen[0]).stem]
    summary = json.loads((packed / "training_summary.json").read_text())
    assert summary["heldout"] == {Path(unseen[0]).stem: morphology_hash(load_robot(unseen[0]))}
    # a held-out robot with a training robot's tree shape is refused, and nothing is written
    with pytest.raises(CheckpointError, match="share a limb-tree shape with a training robot"):
        pack_run(run, tmp_path / "bad", heldout=seen[0])
    assert not (tmp_path / "bad").exists()
