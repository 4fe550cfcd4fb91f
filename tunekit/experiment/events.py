"""Moved to ``tunekit.events`` (the core, which every package may import); kept for older imports."""

from tunekit.events import *  # noqa: F401,F403
