"""Observations: what the agent sees of a sweep.

The classes are registered by ``"module:Class"`` path with their parameter models
(``tunekit.observations.params``, no torch), and the names below are imported on first use:
importing the package (the plugin manager does) and reading the registry import no torch.
"""

import importlib

from tunekit.hookspecs import hookimpl

_EXPORTS = {"Observation": "tunekit.observations.base", "CouplingDeviation": "tunekit.observations.coupling",
            "PCA": "tunekit.observations.pca", "S11Db": "tunekit.observations.s11",
            "S11TimeDomain": "tunekit.observations.time_domain", "Window": "tunekit.observations.window",
            "resolve_window": "tunekit.observations.window"}
__all__ = ["CouplingDeviation", "Observation", "PCA", "S11Db", "S11TimeDomain", "Window", "resolve_window"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'tunekit.observations' has no attribute {name!r}")


@hookimpl
def register_observations(register):
    register("tunekit.observations.s11:S11Db", "s11-db", params="tunekit.observations.params:S11DbParams")
    register("tunekit.observations.pca:PCA", "pca", params="tunekit.observations.params:PCAParams")
    register("tunekit.observations.coupling:CouplingDeviation", "coupling-deviation",
             params="tunekit.observations.params:CouplingDeviationParams")
    register("tunekit.observations.time_domain:S11TimeDomain", "s11-time", params="tunekit.observations.params:S11TimeDomainParams")
