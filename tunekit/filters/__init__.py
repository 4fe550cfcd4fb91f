"""Filter models: screws in, S-parameter sweeps out.

The classes are registered by ``"module:Class"`` path and the names below are imported on first
use, so importing the package (the plugin manager does) imports no torch.
"""

import importlib

from tunekit.hookspecs import hookimpl

_EXPORTS = {"FilterModel": "tunekit.filters.base", "RejectionMask": "tunekit.filters.base", "Spec": "tunekit.filters.base",
            "Sweep": "tunekit.filters.base", "db": "tunekit.filters.base",
            "CouplingMatrixFilter": "tunekit.filters.coupling_matrix"}
__all__ = ["CouplingMatrixFilter", "FilterModel", "RejectionMask", "Spec", "Sweep", "db"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'tunekit.filters' has no attribute {name!r}")


@hookimpl
def register_filter_models(register):
    register("tunekit.filters.coupling_matrix:CouplingMatrixFilter", "coupling-matrix")
    register("tunekit.filters.surrogate:SurrogateFilter", "surrogate")
    register("tunekit.filters.measured:MeasuredFilter", "measured")
    register("tunekit.filters.combline:ComblineFilter", "combline")
