"""ModuMorph: MetaMorph* + hypernetwork-generated per-limb embedding/decoder (HN) and fixed
attention from morphology context only (FA). ``fa``/``hn`` switch each part."""

from hyperpolicy.policies.modumorph.model import ModuMorphConfig, build_modumorph, copy_shared_weights

__all__ = ["ModuMorphConfig", "build_modumorph", "copy_shared_weights"]
