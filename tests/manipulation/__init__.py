"""Tests of the manipulation data stack (Meta-World wrapper, LeRobot datasets, import, checks)."""
