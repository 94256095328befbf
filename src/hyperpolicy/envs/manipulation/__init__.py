"""Language-conditioned manipulation environments (Meta-World v3)."""

from hyperpolicy.envs.manipulation.instructions import INSTRUCTIONS, instruction, paraphrases
from hyperpolicy.envs.manipulation.metaworld_env import (
    CAMERAS,
    MT10,
    MT50,
    MetaWorldConfig,
    MetaWorldEnv,
    ScriptedExpert,
    resolve_tasks,
)

__all__ = [
    "CAMERAS",
    "INSTRUCTIONS",
    "MT10",
    "MT50",
    "MetaWorldConfig",
    "MetaWorldEnv",
    "ScriptedExpert",
    "instruction",
    "paraphrases",
    "resolve_tasks",
]
