"""tunekit-lc-ladder: a lumped LC ladder bandpass filter with trimmer capacitors, as a tunekit plugin.

Installed, it registers the filter model ``lc-ladder`` through the entry point group ``tunekit``::

    [filter]
    kind = "lc-ladder"
    order = 3

This module holds only the hooks: the filter (and torch) is imported when a recipe builds it or on
first use of ``tunekit_lc_ladder.LCLadderFilter``; its parameters (``params.py``) need no torch, so
``tunekit --help`` and ``tunekit list filter`` stay fast with the plugin installed.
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
    # by path, with its torch-free parameter model: the class (and torch) is imported only when a
    # recipe builds it, not for `tunekit list`, `tunekit schema` or `tunekit validate --no-build`
    from tunekit_lc_ladder.params import LCLadderParams

    register("tunekit_lc_ladder.ladder:LCLadderFilter", "lc-ladder", params=LCLadderParams)
