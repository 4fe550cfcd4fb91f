"""Filter models: screws in, S-parameter sweeps out."""

from tunekit.filters.base import FilterModel, RejectionMask, Spec, Sweep, db
from tunekit.filters.coupling_matrix import CouplingMatrixFilter
from tunekit.hookspecs import hookimpl

__all__ = ["CouplingMatrixFilter", "FilterModel", "RejectionMask", "Spec", "Sweep", "db"]


@hookimpl
def register_filter_models(register):
    register(CouplingMatrixFilter, "coupling-matrix")
    from tunekit.filters.measured import MeasuredFilter
    from tunekit.filters.surrogate import SurrogateFilter

    register(SurrogateFilter, "surrogate")
    register(MeasuredFilter, "measured")
