"""tunekit: reinforcement learning for tuning microwave cavity filters."""

__version__ = "0.1.0"

from tunekit.hookspecs import hookimpl  # noqa: E402

__all__ = ["__version__", "hookimpl"]
