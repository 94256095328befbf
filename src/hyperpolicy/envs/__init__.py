"""Environments.

- :mod:`hyperpolicy.envs.locomotion`: universal morphology control (any robot, five terrains),
  single-robot Gymnasium env and a batched multi-robot env.
- :mod:`hyperpolicy.envs.normalizer`: running observation normaliser that ignores padding.
- :mod:`hyperpolicy.envs.manipulation`: language-conditioned Meta-World tasks.
- :mod:`hyperpolicy.envs.registration`: the Gymnasium ids (``hyperpolicy/Flat-v0`` ...,
  ``hyperpolicy/MetaWorld-v0``), registered here.

Only Gymnasium is imported here (the ids' entry points are strings), so that
``import hyperpolicy.envs.<x>`` stays cheap.
"""

from hyperpolicy.envs.registration import register_envs

register_envs()
