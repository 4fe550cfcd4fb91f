"""Observations: what the agent sees of a sweep."""

from tunekit.hookspecs import hookimpl
from tunekit.observations.base import Observation
from tunekit.observations.coupling import CouplingDeviation
from tunekit.observations.pca import PCA
from tunekit.observations.s11 import S11Db
from tunekit.observations.time_domain import S11TimeDomain
from tunekit.observations.window import Window, resolve_window

__all__ = ["CouplingDeviation", "Observation", "PCA", "S11Db", "S11TimeDomain", "Window", "resolve_window"]


@hookimpl
def register_observations(register):
    register(S11Db, "s11-db")
    register(PCA, "pca")
    register(CouplingDeviation, "coupling-deviation")
    register(S11TimeDomain, "s11-time")
