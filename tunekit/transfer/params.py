"""The transfer strategies' recipe parameters, importable without torch.

One ``ComponentParams`` model per strategy (``[transfer] kind = "..."`` and its strategy keys);
the strategy classes take these fields as keyword parameters (``Params``) and ``tunekit.transfer``
registers each class lazily with its model, so ``tunekit list transfer``, ``tunekit schema`` and
``tunekit validate --no-build`` read them without importing torch. A default lives here and
nowhere else.
"""

from __future__ import annotations

from pydantic import Field

from tunekit.registry import ComponentParams
from tunekit.settings import LayerWidths


class NoTransferParams(ComponentParams):
    """``none`` (``tunekit.transfer.strategies.NoTransfer``) takes no parameters."""


class LinearMappingParams(ComponentParams):
    """Parameters of ``linear`` (``tunekit.transfer.strategies.LinearMapping``)."""

    max_condition: float = Field(1e4, description=(
        "largest condition number accepted for the placements' design matrix and for A"))


class MLPMappingParams(ComponentParams):
    """Parameters of ``mlp`` (``tunekit.transfer.strategies.MLPMapping``)."""

    hidden: LayerWidths = Field((64, 64), description="hidden layer widths of the residual network")
    epochs: int = Field(3000, description="most full-batch training steps")
    lr: float = Field(3e-3, description="Adam learning rate")
    weight_decay: float = Field(1e-4, description="L2 penalty on the weights (AdamW)")
    validation_fraction: float = Field(0.2, description=(
        "share of the pairs held out for early stopping (at least 2 pairs)"))
    patience: int = Field(300, description="stop after this many steps without a better held-out error")
    max_condition: float = Field(1e4, description="as for the linear map")
