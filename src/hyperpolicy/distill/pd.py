"""Policy-distillation (PD) robots: mutants of the training robots (thesis ch. 7).

Every training robot gets ``variants_per_robot`` mutants, each made by 1-3 random mutation operators
(:func:`hyperpolicy.morphology.design.mutate`); the originals are kept in the set by default. More PD
robots widen the task space the student sees (thesis: 100 -> 1000 PD robots raises test return 6-15 %).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hyperpolicy.morphology.tree import Morphology


@dataclass(frozen=True)
class PDConfig:
    variants_per_robot: int = 9
    """Mutants per training robot (9 + the original = 10x the training set)."""
    min_mutations: int = 1
    max_mutations: int = 3
    include_originals: bool = True
    seed: int = 0

    def __post_init__(self):
        if self.variants_per_robot < 0:
            raise ValueError(f"PDConfig.variants_per_robot must be >= 0, got {self.variants_per_robot}")
        if not 1 <= self.min_mutations <= self.max_mutations <= 3:
            raise ValueError("PDConfig: need 1 <= min_mutations <= max_mutations <= 3")
        if self.variants_per_robot == 0 and not self.include_originals:
            raise ValueError("PDConfig: no robots (variants_per_robot = 0 and include_originals = false)")


def make_pd_robots(train: list[Morphology], config: PDConfig = PDConfig(), max_limbs: int = 12) -> list[Morphology]:
    """The PD robot set: (originals +) mutants named ``<robot>-pd<k>``, all with at most ``max_limbs`` limbs."""
    from hyperpolicy.morphology.design import mutate
    from hyperpolicy.morphology.design.mutations import DesignError

    rng = np.random.default_rng(config.seed)
    out = list(train) if config.include_originals else []
    for m in train:
        k_made, tries = 0, 0
        while k_made < config.variants_per_robot:
            tries += 1
            if tries > 20 * max(1, config.variants_per_robot):
                raise DesignError(f"{m.name}: could not make {config.variants_per_robot} PD variants "
                                  f"with <= {max_limbs} limbs")
            k = int(rng.integers(config.min_mutations, config.max_mutations + 1))
            try:
                mutant, _ = mutate(m, k, rng)
            except DesignError:
                continue
            if mutant.num_limbs > max_limbs:
                continue
            out.append(dataclasses.replace(mutant, name=f"{m.name}-pd{k_made}"))
            k_made += 1
    return out
