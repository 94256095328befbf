"""Environments.

- :mod:`hyperpolicy.envs.locomotion`: universal morphology control (any robot, five terrains),
  single-robot Gymnasium env and a batched multi-robot env.
- :mod:`hyperpolicy.envs.normalizer`: running observation normaliser that ignores padding.
- :mod:`hyperpolicy.envs.manipulation`: language-conditioned Meta-World tasks.

Nothing is imported here so that ``import hyperpolicy.envs.<x>`` stays cheap.
"""
