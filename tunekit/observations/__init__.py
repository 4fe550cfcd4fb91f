"""Observations: what the agent sees of a sweep."""
