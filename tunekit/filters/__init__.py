"""Filter models: screws in, S-parameter sweeps out."""

from tunekit.filters.base import FilterModel, RejectionMask, Spec, Sweep, db

__all__ = ["FilterModel", "RejectionMask", "Spec", "Sweep", "db"]
