"""tunekit-lc-ladder: a lumped LC ladder bandpass filter with trimmer capacitors, as a tunekit plugin.

Installed, it registers the filter model ``lc-ladder`` through the entry point group ``tunekit``::

    [filter]
    kind = "lc-ladder"
    order = 3

This module holds only the hooks: the filter (and torch) is imported inside them and on first use
of ``tunekit_lc_ladder.LCLadderFilter``, so ``tunekit --help`` stays fast with the plugin installed.
"""

from tunekit import hookimpl

__version__ = "0.1.0"
__all__ = ["LCLadderFilter", "chebyshev_g_values"]


def __getattr__(name: str):
    if name in __all__:
        from tunekit_lc_ladder import ladder

        return getattr(ladder, name)
    raise AttributeError(f"module 'tunekit_lc_ladder' has no attribute {name!r}")


@hookimpl
def register_filter_models(register):
    # by path: the class (and torch) is imported when a recipe builds it or its parameters are read,
    # not for `tunekit plugins` or a recipe that uses another filter
    register("tunekit_lc_ladder.ladder:LCLadderFilter", "lc-ladder")
