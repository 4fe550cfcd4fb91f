"""Data sets of (screw positions -> S-parameter sweep) pairs, and the filter models read from them.

- ``tunekit.data.dataset``: the HDF5 format (``Dataset``, ``DatasetWriter``, ``read_dataset``);
- ``tunekit.data.importers``: wide CSV files and Touchstone folders;
- ``tunekit.data.sampling``: random pairs from any filter model (the robot's procedure);
- ``tunekit.data.fitting``: neural surrogates (``tunekit.data.surrogate``) fitted to a set;
- the filter models ``surrogate`` (``tunekit.data.surrogate``: a fitted network) and ``measured``
  (``tunekit.data.measured``: interpolation between a set's measured states), registered here by
  path with their torch-free parameter models (``tunekit.data.params``).

It builds on ``tunekit.filters`` (the ``FilterModel`` contract, ``Spec``, ``Sweep``); ``tunekit.filters``
never imports it.

Commands: ``tunekit dataset sample|import|info`` and ``tunekit surrogate fit|info``.
"""

import importlib

from tunekit.hookspecs import hookimpl

__all__ = ["Dataset", "DatasetError", "DatasetWriter", "read_dataset", "write_dataset"]


def __getattr__(name: str):  # imported on first use: the plugin manager imports this package
    if name in __all__:
        return getattr(importlib.import_module("tunekit.data.dataset"), name)
    raise AttributeError(f"module 'tunekit.data' has no attribute {name!r}")


@hookimpl
def register_filter_models(register):
    register("tunekit.data.surrogate:SurrogateFilter", "surrogate", params="tunekit.data.params:SurrogateParams")
    register("tunekit.data.measured:MeasuredFilter", "measured", params="tunekit.data.params:MeasuredParams")
