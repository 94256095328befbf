"""``hyperpolicy train --out RUN --resume`` continues a run from its directory alone (as the README shows)."""

from __future__ import annotations

from hyperpolicy.cli import main
from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.ppo import train
from hyperpolicy.runs.checkpoint import load_checkpoint


def test_resume_needs_only_out(tmp_path, capsys):
    assert main(["robots", "generate", "--n", "1", "--seed", "0", "--out", str(tmp_path / "robots")]) == 0
    robot = next((tmp_path / "robots" / "xml").glob("*.xml"))
    cfg = TrainConfig(policy="mlp", task="flat", robots=(str(robot),), seed=0, policy_overrides={"hidden": (16,)},
                      task_overrides={"episode_length": 20},
                      ppo=PPOConfig(total_steps=2 * 2 * 16, num_envs=2, rollout_steps=16, epochs=1, minibatch_size=16,
                                    num_workers=0, target_kl=None))
    run = tmp_path / "run"
    train(cfg, run, max_iterations=1, log=lambda s: None)  # an interrupted run: 1 of its 2 iterations
    assert load_checkpoint(run)["state"]["iteration"] == 1
    assert main(["train", "--out", str(run), "--resume"]) == 0
    assert load_checkpoint(run)["state"]["iteration"] == 2
    assert "resumed" in capsys.readouterr().out


def test_a_new_run_still_needs_policy_and_robots(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "r")]) == 2
    assert "--policy and --robots are required (unless --resume)" in capsys.readouterr().err
    assert main(["train", "--policy", "mlp", "--out", str(tmp_path / "r")]) == 2
    assert "--robots is required (unless --resume)" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_update_threads_rule(monkeypatch):
    """The PPO update's torch threads: --threads, else $OMP_NUM_THREADS, else 1 (docs/design.md, "Threads and
    workers": 2 threads collapse when another job shares the cores)."""
    from types import SimpleNamespace

    from hyperpolicy.cli.train import update_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert update_threads(SimpleNamespace(threads=None)) == 1
    assert update_threads(SimpleNamespace(threads=2)) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert update_threads(SimpleNamespace(threads=None)) == 3
    assert update_threads(SimpleNamespace(threads=1)) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "auto")
    assert update_threads(SimpleNamespace(threads=None)) == 1
