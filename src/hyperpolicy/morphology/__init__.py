"""Robot morphologies: the typed limb tree, MJCF import/export, per-limb features.

>>> from hyperpolicy.morphology import from_mjcf, to_mjcf
>>> robot = from_mjcf("path/to/robot.xml")      # any MuJoCo robot with hinge-joint limbs
>>> print(robot.tree_str())

The UNIMAL-style design space (generator, mutations, variants, robot sets) is in
:mod:`hyperpolicy.morphology.design`.
"""

from hyperpolicy.morphology.mjcf import compile_model, from_mjcf, to_mjcf, with_inertia
from hyperpolicy.morphology.tree import (
    Geom,
    Inertial,
    Joint,
    Limb,
    Morphology,
    MorphologyError,
    RootJoint,
    diff,
)

__all__ = [
    "Geom", "Inertial", "Joint", "Limb", "Morphology", "MorphologyError", "RootJoint", "compile_model",
    "diff", "from_mjcf", "to_mjcf", "with_inertia",
]
