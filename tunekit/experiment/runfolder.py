"""Moved to ``tunekit.runfolder`` (the core, which every package may import); kept for older imports."""

from tunekit.runfolder import *  # noqa: F401,F403
