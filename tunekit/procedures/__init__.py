"""Procedures: what a user runs end to end, composed from the component packages below them.

- ``apply``: tune units on a bench with a trained run's policy (``tunekit apply``); ``production``:
  unit after unit with one record each and a report (``tunekit apply --units/--serials``).
- ``transfer``: the transfer experiment of a recipe's ``[transfer]`` table (``tunekit transfer``).
- ``identification``: a unit's screw model, Qu, fixture and dispersion as a twin (``tunekit identify``).
- ``tune``: the optuna search over a recipe's ``[tune.space]`` (``tunekit tune``).

A procedure may import any package below it (core, components, env, agents, transfer strategies,
runs, experiment) and another procedure; nothing below imports a procedure.
"""
