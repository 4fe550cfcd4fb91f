"""tunekit-lc-ladder: a lumped LC ladder bandpass filter with trimmer capacitors, as a tunekit plugin.

Installed, it registers the filter model ``lc-ladder`` through the entry point group ``tunekit``::

    [filter]
    kind = "lc-ladder"
    order = 3
"""

from tunekit import hookimpl

from tunekit_lc_ladder.ladder import LCLadderFilter, chebyshev_g_values

__version__ = "0.1.0"
__all__ = ["LCLadderFilter", "chebyshev_g_values"]


@hookimpl
def register_filter_models(register):
    register(LCLadderFilter, "lc-ladder")
