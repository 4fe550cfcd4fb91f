"""Moved to ``tunekit.settings`` (the core, which every package may import); kept for older imports."""

from tunekit.settings import *  # noqa: F401,F403
