"""Experiments: run folders, the runner, evaluation, progress."""
