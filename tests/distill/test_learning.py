"""Slow: distilling the shipped teacher gives specialists that walk like it (run with -m slow)."""

from __future__ import annotations

import numpy as np
import pytest

from hyperpolicy.cli.quickstart import TEACHER
from hyperpolicy.distill.collect import collect
from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.evaluate import evaluate_student
from hyperpolicy.distill.train import distill, load_student
from hyperpolicy.morphology.design import generate_robots, write_robot_set
from hyperpolicy.rl.evaluate import evaluate_policy, load_run


@pytest.mark.slow
def test_specialists_reach_most_of_the_teacher_return(tmp_path):
    teacher = load_run(TEACHER)
    robots = generate_robots(12, seed=0, prefix="train")[:6]  # six of the teacher's training robots
    write_robot_set(tmp_path / "r", robots)
    files = sorted(str(f) for f in (tmp_path / "r" / "xml").glob("*.xml"))
    data = collect(teacher, files, 4000, tmp_path / "d", progress=False, log=lambda s: None)
    run = distill(DistillConfig(data=str(data), epochs=8, batch_size=1024), tmp_path / "s", log=lambda s: None)
    student = evaluate_student(load_student(run), files)["mean_return"]
    ref = evaluate_policy(teacher, files, episodes=1, deterministic=True)["mean_return"]
    untrained = load_student(run)
    for p in untrained.student.parameters():  # a student that learned nothing, for contrast
        p.data.zero_()
    zero = evaluate_student(untrained, files)["mean_return"]
    print(f"teacher {ref:.1f}, specialist {student:.1f}, zero policy {zero:.1f}")
    assert np.isfinite(student) and student >= 0.7 * ref and student > zero + 0.5 * (ref - zero)
