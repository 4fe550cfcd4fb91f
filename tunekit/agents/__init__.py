"""Agents: learners and classical tuners that move screws."""
