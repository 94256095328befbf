"""Demonstration datasets in the LeRobot v3.0 format: writing, reading, checking and importing.

Heavy modules (torch, h5py, the simulator) are imported by the submodules that need them:
``hyperpolicy.data.dataset`` (PyTorch), ``hyperpolicy.data.collect`` (Meta-World),
``hyperpolicy.data.hdf5_import`` (robomimic/LIBERO). The batch keys live in :mod:`hyperpolicy.keys`.
"""

from hyperpolicy.data.check import Problem, check_dataset
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.lerobot import DatasetMeta, DatasetWriter, Feature

__all__ = ["DatasetError", "DatasetMeta", "DatasetWriter", "Feature", "Problem", "check_dataset"]
