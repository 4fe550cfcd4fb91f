"""The recipe parameters of the filter models read from data (``surrogate``, ``measured``), importable
without torch: ``tunekit.data`` registers the classes by path with these models, as
``tunekit.filters.params`` does for the physical models.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from tunekit.registry import ComponentParams


class SurrogateParams(ComponentParams):
    """Parameters of ``surrogate`` (``tunekit.data.surrogate.SurrogateFilter``)."""

    path: Annotated[str, Field(description="the surrogate file (``.pt``), relative to the current directory")]
    num_screws: Annotated[Annotated[int, Field(ge=1)] | None, Field(description=(
        "expected number of screws; the file must match (none to take the file's)"))] = None
    passband_mhz: Annotated[tuple[float, float] | None, Field(description=(
        "spec passband ``[f1, f2]``, MHz; default the spec stored with the data set"))] = None
    return_loss_db: Annotated[Annotated[float, Field(gt=0, lt=100)] | None, Field(description=(
        "spec return loss, dB; default the stored spec's (20 when only passband_mhz is given)"))] = None
    allow_other_version: Annotated[bool, Field(description=(
        "load a file written by another tunekit version (with a warning)"))] = False
    dtype: Annotated[Literal["float32", "float64"], Field(description=(
        "torch dtype the model computes and returns in"))] = "float32"


class MeasuredParams(ComponentParams):
    """Parameters of ``measured`` (``tunekit.data.measured.MeasuredFilter``)."""

    path: Annotated[str, Field(description=(
        "the data set file (``.h5``; ``tunekit dataset sample`` or ``tunekit dataset import``)"))]
    neighbours: Annotated[int, Field(ge=1, description="how many nearest measured states are blended (k)")] = 8
    power: Annotated[float, Field(gt=0, description="inverse-distance exponent (weights 1 / d^power)")] = 2.0
    beyond_hull: Annotated[Literal["error", "clamp"], Field(description=(
        "``error`` refuses a state outside the measured hull; ``clamp`` projects it onto the bounding box of the "
        "measurements, with a warning"))] = "error"
    max_distance: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "the farthest a state may be from its nearest measurement, in screw ranges (1.0 = a screw's full range); "
        "default twice the largest nearest-neighbour distance of the measurements"))] = None
    num_screws: Annotated[Annotated[int, Field(ge=1)] | None, Field(description=(
        "expected number of screws; the data set must match (none to take its count)"))] = None
    passband_mhz: Annotated[tuple[float, float] | None, Field(description=(
        "spec passband ``[f1, f2]``, MHz; default the data set's spec"))] = None
    return_loss_db: Annotated[Annotated[float, Field(gt=0, lt=100)] | None, Field(description=(
        "spec return loss, dB; default the data set's (20 when only passband_mhz is given)"))] = None
    dtype: Annotated[Literal["float32", "float64"], Field(description=(
        "torch dtype the model computes and returns in"))] = "float64"
