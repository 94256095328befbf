"""Slow: distilling the shipped teacher gives specialists that walk like it (run with -m slow)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hyperpolicy.cli.quickstart import TEACHER
from hyperpolicy.distill.collect import collect
from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.evaluate import evaluate_student, imitation_kl
from hyperpolicy.distill.students import StudentPolicy
from hyperpolicy.distill.train import distill, load_student, student_run
from hyperpolicy.morphology.design import generate_robots, write_robot_set
from hyperpolicy.rl.evaluate import evaluate_policy, load_run


@pytest.mark.slow
def test_specialists_reach_most_of_the_teacher_return(tmp_path):
    teacher = load_run(TEACHER)
    robots = generate_robots(12, seed=0, prefix="train")[:6]  # six of the teacher's training robots
    write_robot_set(tmp_path / "r", robots)
    files = sorted(str(f) for f in (tmp_path / "r" / "xml").glob("*.xml"))
    data = collect(teacher, files, 4000, tmp_path / "d", progress=False, log=lambda s: None)
    fresh = collect(teacher, files, 500, tmp_path / "fresh", seed=7, progress=False, log=lambda s: None)
    run = distill(DistillConfig(data=str(data), epochs=8, batch_size=1024), tmp_path / "s", log=lambda s: None)
    trained = load_student(run)
    student = evaluate_student(trained, files)["mean_return"]
    ref = evaluate_policy(teacher, files, episodes=1, deterministic=True)["mean_return"]
    # imitation on fresh teacher rollouts, against the same student before training
    torch.manual_seed(0)
    init = StudentPolicy(trained.policy.policy_name, trained.policy.config, trained.policy.log_std)
    baseline = student_run(trained.config, init, trained.obs_norm, trained.bounds, trained.path, 0,
                           trained.info["manifest"])
    kl, kl0 = imitation_kl(trained, fresh)["mean_kl"], imitation_kl(baseline, fresh)["mean_kl"]
    print(f"teacher {ref:.1f}, specialist {student:.1f}; imitation KL {kl:.4f} (untrained student: {kl0:.4f})")
    assert np.isfinite(student) and student >= 0.7 * ref
    assert kl < 0.2 * kl0
