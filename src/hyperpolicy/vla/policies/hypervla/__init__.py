"""``hypervla``: a hypernetwork over the instruction and the first image generates the base policy."""

from hyperpolicy.vla.policies.hypervla.configuration import HyperVLAConfig
from hyperpolicy.vla.policies.hypervla.modeling import HyperNetwork, HyperVLAPolicy, Specialist

__all__ = ["HyperNetwork", "HyperVLAConfig", "HyperVLAPolicy", "Specialist"]
