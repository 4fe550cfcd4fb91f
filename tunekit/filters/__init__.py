"""Filter models: screws in, S-parameter sweeps out (the models read from data, ``surrogate`` and
``measured``, live in ``tunekit.data``, which imports this package, never the other way).

The classes are registered by ``"module:Class"`` path with their parameter models
(``tunekit.filters.params``, no torch), and the names below are imported on first use: importing
the package (the plugin manager does) and reading the registry (``tunekit list filter``, ``tunekit
schema``, ``tunekit validate --no-build``) import no torch.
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
    register("tunekit.filters.coupling_matrix:CouplingMatrixFilter", "coupling-matrix", params="tunekit.filters.params:CouplingMatrixParams")
    register("tunekit.filters.combline:ComblineFilter", "combline", params="tunekit.filters.params:ComblineParams")
