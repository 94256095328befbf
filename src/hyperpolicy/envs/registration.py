"""Gymnasium ids of the hyperpolicy environments, registered when :mod:`hyperpolicy.envs` is imported.

>>> import gymnasium, hyperpolicy.envs
>>> env = gymnasium.make("hyperpolicy/Flat-v0", robot="ant.xml", episode_length=500)
>>> envs = gymnasium.make_vec("hyperpolicy/Incline-v0", num_envs=4, robot="ant.xml")
>>> env = gymnasium.make("hyperpolicy/MetaWorld-v0", task="reach-v3", render=False)

Without importing anything first, Gymnasium's module prefix does the import:
``gymnasium.make("hyperpolicy.envs:hyperpolicy/Flat-v0", robot=...)``.

The entry points are strings, so registering imports neither MuJoCo scenes nor Meta-World; the env's
module is imported by the first ``make``. Episodes end inside the env (``episode_length``,
``max_episode_steps``), so no ``TimeLimit`` wrapper is added.
"""

from __future__ import annotations

import gymnasium

NAMESPACE = "hyperpolicy"

#: Gymnasium id -> locomotion task name (hyperpolicy.envs.locomotion.tasks)
LOCOMOTION_IDS = {
    f"{NAMESPACE}/Flat-v0": "flat",
    f"{NAMESPACE}/Incline-v0": "incline",
    f"{NAMESPACE}/Exploration-v0": "exploration",
    f"{NAMESPACE}/VariableTerrain-v0": "variable_terrain",
    f"{NAMESPACE}/Obstacles-v0": "obstacles",
}
METAWORLD_ID = f"{NAMESPACE}/MetaWorld-v0"


def register_envs() -> None:
    """Register every id above (idempotent)."""
    for env_id, task in LOCOMOTION_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="hyperpolicy.envs.locomotion.env:LocomotionEnv",
                               kwargs={"task": task})
    if METAWORLD_ID not in gymnasium.registry:
        gymnasium.register(METAWORLD_ID, entry_point="hyperpolicy.envs.manipulation.metaworld_env:MetaWorldEnv")
