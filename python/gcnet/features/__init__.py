"""Point descriptors: multi-scale FPFH (fpfh.py). The learned GCNet descriptors come from the
network (:mod:`gcnet.model`); the methods that use descriptors live in :mod:`gcnet.methods`."""

from .fpfh import fpfh

__all__ = ["fpfh"]
