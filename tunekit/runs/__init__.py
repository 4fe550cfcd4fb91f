"""A trained run as the packages above use it: build what a recipe composes, save and load its
checkpoints, load a finished run's policy (``load_trained``) and step an agent (``step_loop``).

``tunekit.experiment`` trains with these; ``tunekit.transfer`` and ``tunekit.hardware`` load
trained runs with them, so neither needs ``experiment``.
"""

from tunekit.runs.build import Built, build, fingerprint
from tunekit.runs.checkpoint import CHECKPOINT_FORMAT, check_fingerprint, load_checkpoint
from tunekit.runs.loading import TrainedRun, load_trained
from tunekit.runs.loop import step_loop

__all__ = ["CHECKPOINT_FORMAT", "Built", "TrainedRun", "build", "check_fingerprint", "fingerprint", "load_checkpoint",
           "load_trained", "step_loop"]
