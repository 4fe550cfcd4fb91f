"""Policy transfer to a new unit (Wang & Ou 2022, section 3.4): inverse model, mappings, target units.

- ``inverse``: the inverse model g, a measured curve -> the old unit's screw positions;
- ``strategies``: the mappings h, old -> new positions (``none``, ``linear``, ``mlp``), registered
  in the ``transfer`` registry;
- ``targets``: new units built from the trained one (scaled, shifted, warped, noisy, another seed);
- ``policy``: the transferring phase, the old policy acting on the new unit;
- ``recorder``: the (screw positions -> sweep) pairs a training run keeps for g;
- ``procedure``: ``tunekit transfer RECIPE``, fit and evaluate into a run folder.
"""

from tunekit.hookspecs import hookimpl
from tunekit.transfer.strategies import LinearMapping, MLPMapping, MappingError, NoTransfer, TransferStrategy

__all__ = ["LinearMapping", "MLPMapping", "MappingError", "NoTransfer", "TransferStrategy"]


@hookimpl
def register_transfer_strategies(register):
    register(NoTransfer, "none")
    register(LinearMapping, "linear")
    register(MLPMapping, "mlp")
