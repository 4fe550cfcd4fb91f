"""Data sets of (screw positions -> S-parameter sweep) pairs: format, importers, sampling, fitting.

- ``tunekit.data.dataset``: the HDF5 format (``Dataset``, ``DatasetWriter``, ``read_dataset``);
- ``tunekit.data.importers``: wide CSV files and Touchstone folders;
- ``tunekit.data.sampling``: random pairs from any filter model (the robot's procedure);
- ``tunekit.data.fitting``: neural surrogates (``tunekit.filters.surrogate``) fitted to a set.

Commands: ``tunekit dataset sample|import|info`` and ``tunekit surrogate fit|info``.
"""

import importlib

__all__ = ["Dataset", "DatasetError", "DatasetWriter", "read_dataset", "write_dataset"]


def __getattr__(name: str):  # imported on first use: the plugin manager imports this package
    if name in __all__:
        return getattr(importlib.import_module("tunekit.data.dataset"), name)
    raise AttributeError(f"module 'tunekit.data' has no attribute {name!r}")
