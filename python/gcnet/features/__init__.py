"""Point descriptors: multi-scale FPFH (fpfh.py) and, later, learned GCNet features."""

from .fpfh import fpfh

__all__ = ["fpfh"]
