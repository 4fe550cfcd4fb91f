"""Moved to ``tunekit.env.evaluation`` (below transfer and hardware, which use it); kept for older imports."""

from tunekit.env.evaluation import *  # noqa: F401,F403
from tunekit.env.evaluation import evaluate, evaluation_units  # noqa: F401
