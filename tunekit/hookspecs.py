"""The hooks a tunekit plugin implements.

Every hook receives one ``register(cls, name)`` callable. Built-in components register through the
very same hooks (see ``tunekit.plugins.BUILTIN_PLUGINS``). A hook implementation may take fewer
arguments than its spec, so specs can grow without breaking plugins.

``register("module:Class", name, params=Model)`` registers a class without importing it: its module
is imported when the component is built, so a plugin whose classes need torch keeps ``tunekit list``
and ``tunekit validate --no-build`` fast by declaring ``Model`` (the class's ``Params``) in a module
that does not import torch; ``params="module:Model"`` imports the model too only when its parameters
are first read.

Example plugin module::

    from tunekit import hookimpl

    @hookimpl
    def register_filter_models(register):
        register(LCLadderFilter, "lc-ladder")
"""

from __future__ import annotations

import pluggy

PROJECT = "tunekit"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def register_filter_models(register):
    """Register filter model classes (``tunekit.filters.FilterModel``): ``register(cls, name)``."""


@hookspec
def register_observations(register):
    """Register observation classes (``tunekit.observations.Observation``)."""


@hookspec
def register_reward_terms(register):
    """Register reward term classes (``tunekit.rewards.RewardTerm``)."""


@hookspec
def register_agents(register):
    """Register agent classes (``tunekit.agents.Agent``)."""


@hookspec
def register_transfer_strategies(register):
    """Register policy-transfer strategy classes (``tunekit.transfer.TransferStrategy``)."""


@hookspec
def register_hardware_backends(register):
    """Register hardware backend classes (VNA + screw robot benches)."""


@hookspec
def register_commands(cli):
    """Add commands to the ``tunekit`` click group: ``@cli.command()``."""
