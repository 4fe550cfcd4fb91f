"""Policy transfer to a new unit (Wang & Ou 2022, section 3.4): inverse model, mappings, target units.

- ``inverse``: the inverse model g, a measured curve -> the old unit's screw positions;
- ``strategies``: the mappings h, old -> new positions (``none``, ``linear``, ``mlp``), registered
  in the ``transfer`` registry;
- ``targets``: new units built from the trained one (scaled, shifted, warped, noisy, another seed);
- ``policy``: the transferring phase, the old policy acting on the new unit;
- ``recorder``: the (screw positions -> sweep) pairs a training run keeps for g;
- ``procedure``: ``tunekit transfer RECIPE``, fit and evaluate into a run folder.

The strategies are registered by ``"module:Class"`` path with their parameter models
(``tunekit.transfer.params``, no torch), and the names below are imported on first use: importing
the package (the plugin manager does) and reading the registry import no torch.
"""

import importlib

from tunekit.hookspecs import hookimpl

__all__ = ["LinearMapping", "MLPMapping", "MappingError", "NoTransfer", "TransferStrategy"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("tunekit.transfer.strategies"), name)
    raise AttributeError(f"module 'tunekit.transfer' has no attribute {name!r}")


@hookimpl
def register_transfer_strategies(register):
    register("tunekit.transfer.strategies:NoTransfer", "none", params="tunekit.transfer.params:NoTransferParams")
    register("tunekit.transfer.strategies:LinearMapping", "linear", params="tunekit.transfer.params:LinearMappingParams")
    register("tunekit.transfer.strategies:MLPMapping", "mlp", params="tunekit.transfer.params:MLPMappingParams")
