"""Reward terms: how an expert judges a screw move."""
