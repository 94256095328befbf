"""Policy-distillation (PD) robots: mutants of the training robots (thesis ch. 7).

Every training robot gets ``variants_per_robot`` distinct mutants, each made by 1-3 random mutation
operators (:func:`hyperpolicy.morphology.design.mutations.make_mutants`, the same as
``hyperpolicy robots mutate``); the originals stay in the set by default. More PD robots widen the
task space the student sees (thesis: 100 -> 1000 PD robots raises test return by 6-15 %).
"""

from __future__ import annotations

from dataclasses import dataclass

from hyperpolicy.morphology.design.mutations import make_mutants
from hyperpolicy.morphology.tree import Morphology
from hyperpolicy.utils.config import check_field_types


@dataclass(frozen=True)
class PDConfig:
    variants_per_robot: int = 9
    """Mutants per training robot (9 + the original = 10x the training set, the thesis ratio)."""
    min_mutations: int = 1
    """Fewest mutation operators applied to make one mutant."""
    max_mutations: int = 3
    """Most mutation operators applied to make one mutant (at most 3)."""
    include_originals: bool = True
    """Keep the training robots themselves in the PD set."""
    seed: int = 0
    """Seed of the mutations."""

    def __post_init__(self):
        check_field_types(self)  # a string where a number belongs is named, not compared with '<'
        if self.variants_per_robot < 0:
            raise ValueError(f"PDConfig.variants_per_robot must be >= 0, got {self.variants_per_robot}")
        if not 1 <= self.min_mutations <= self.max_mutations <= 3:
            raise ValueError("PDConfig: need 1 <= min_mutations <= max_mutations <= 3")
        if self.variants_per_robot == 0 and not self.include_originals:
            raise ValueError("PDConfig: no robots (variants_per_robot = 0 and include_originals = false)")


def make_pd_robots(train: list[Morphology], config: PDConfig = PDConfig()) -> tuple[list[Morphology], dict]:
    """The PD robot set ((originals +) mutants named ``<robot>-pd<k>``) and the mutation log."""
    mutants, ops_log, _ = make_mutants(train, config.variants_per_robot, config.seed, suffix="pd",
                                       mutations=(config.min_mutations, config.max_mutations))
    return (list(train) if config.include_originals else []) + mutants, ops_log
