"""The recipe parameters of ``lc-ladder`` (``[filter] kind = "lc-ladder"``), importable without torch.

The hook registers the filter by path with this model, so ``tunekit list filter`` and ``tunekit
validate --no-build`` read it without importing the filter's module (and torch).
"""

from typing import Annotated, Literal

from pydantic import Field

from tunekit.registry import ComponentParams


class LCLadderParams(ComponentParams):
    """The ladder's design, its sweep and spec, its trimmers and its manufacturing spread."""

    order: Annotated[int, Field(ge=1, le=15, description=(
        "number of resonators N (= number of trimmer screws)"))] = 3
    centre_mhz: Annotated[float, Field(gt=0, description=(
        "geometric centre frequency f0 = sqrt(f1 f2) of the passband, MHz"))] = 100.0
    bandwidth_mhz: Annotated[float, Field(gt=0, description="passband width f2 - f1, MHz")] = 20.0
    design_return_loss_db: Annotated[float, Field(gt=0, lt=60, description=(
        "return loss the prototype is designed for, dB (above the spec's)"))] = 26.0
    return_loss_db: Annotated[float, Field(gt=0, lt=60, description=(
        "spec: S11 <= -return_loss_db over the passband, dB"))] = 20.0
    span_mhz: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "width of the sweep, centred on the passband, MHz (default twice the bandwidth)"))] = None
    num_points: Annotated[int, Field(ge=2, le=100_000, description="points of the sweep")] = 201
    impedance_ohm: Annotated[float, Field(gt=0, description="source impedance Z0, ohm")] = 50.0
    q_inductor: Annotated[float, Field(gt=0, allow_inf_nan=True, description=(
        "quality factor of every inductor (inf: lossless)"))] = 200.0
    trimmer_sensitivity: Annotated[float, Field(gt=0, lt=0.3, description=(
        "relative capacitance change per screw unit"))] = 0.06
    cap_tolerance: Annotated[float, Field(ge=0, lt=0.5, description=(
        "manufacturing: capacitors deviate uniformly within +-this fraction"))] = 0.03
    inductor_tolerance: Annotated[float, Field(ge=0, lt=0.5, description=(
        "manufacturing: inductors deviate uniformly within +-this fraction"))] = 0.01
    sensitivity_spread: Annotated[float, Field(ge=0, le=1, description=(
        "manufacturing: log-normal spread of each trimmer's sensitivity"))] = 0.1
    screw_limit: Annotated[float, Field(gt=0, description=(
        "every trimmer turns within [-screw_limit, +screw_limit], normalised units"))] = 3.0
    dtype: Annotated[Literal["float32", "float64"], Field(description=(
        "torch dtype of the returned tensors (the cascade runs in float64)"))] = "float32"
