"""The observations' recipe parameters, importable without torch.

One ``ComponentParams`` model per observation (``[observation] kind = "..."`` and its keys); the
observation classes take these fields as keyword parameters (``Params``) and
``tunekit.observations`` registers each class lazily with its model, so ``tunekit list
observation``, ``tunekit schema`` and ``tunekit validate --no-build`` read them without importing
torch. A default lives here and nowhere else.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from tunekit.registry import ComponentParams

WindowName = Literal["full", "passband"]
"""A named frequency window (``tunekit.observations.window.resolve_window``): the whole sweep or the spec's passband."""

WindowMhz = Annotated[tuple[float, float] | None, Field(description="``[start, stop]`` window in MHz, inside the sweep")]


class S11DbParams(ComponentParams):
    """Parameters of ``s11-db`` (``tunekit.observations.s11.S11Db``)."""

    window: WindowName = Field("full", description=(
        "``full`` sweep or the spec's ``passband``; ignored when window_mhz or window_fraction is set"))
    window_mhz: WindowMhz = None
    window_fraction: tuple[float, float] | None = Field(None, description=(
        "``[start, stop]`` window as fractions of the sweep span (``[0.25, 0.75]`` is the central half)"))
    complex_s11: bool = Field(False, description="also give Re and Im of S11 on the window")
    s21: bool = Field(False, description=(
        "also give S21 (dB, and Re/Im with complex_s11); the filter model must measure S21"))
    screw_moves: bool = Field(False, description="also give the screw moves since the episode start (off by default)")
    db_scale: float = Field(0.05, description="factor on dB values, so that -20 dB reads -1 at the default 0.05")


class PCAParams(ComponentParams):
    """Parameters of ``pca`` (``tunekit.observations.pca.PCA``)."""

    n_components: Annotated[int, Field(ge=1)] = Field(20, description=(
        "number of features; at most the window's points and the number of samples"))
    num_samples: Annotated[int, Field(ge=1, le=10_000_000)] = Field(2000, description=(
        "random screw states the basis is fitted on"))
    window: WindowName = Field("full", description=(
        "``full`` sweep or the spec's ``passband``; ignored when window_mhz or window_fraction is set"))
    window_mhz: WindowMhz = None
    window_fraction: tuple[float, float] | None = Field(None, description=(
        "``[start, stop]`` window as fractions of the sweep span"))
    whiten: bool = Field(True, description=(
        "divide each feature by its standard deviation over the samples (unit variance, which networks prefer); "
        "false gives raw projections in dB"))


class CouplingDeviationParams(ComponentParams):
    """Parameters of ``coupling-deviation`` (``tunekit.observations.coupling.CouplingDeviation``)."""

    scale: Annotated[float, Field(gt=0)] = Field(0.05, description=(
        "deviation that reads 1.0, normalised coupling units"))
    clip: Annotated[float, Field(gt=0)] = Field(10.0, description="features are clipped to this magnitude")
    residual: bool = Field(True, description="append the log10 fit residual (noise units)")
    screw_moves: bool = Field(False, description="append the screw moves since the episode start")
    noise_db: Annotated[float, Field(gt=0)] = Field(0.05, description=(
        "trace noise of |S| the residual is measured against, dB"))
    noise_deg: Annotated[float, Field(gt=0)] = Field(0.5, description="trace noise of the phase, degrees")
    iterations: Annotated[int, Field(ge=1, le=1000)] = Field(40, description="LM iterations per extraction stage")


class S11TimeDomainParams(ComponentParams):
    """Parameters of ``s11-time`` (``tunekit.observations.time_domain.S11TimeDomain``)."""

    band_bandwidths: float = Field(2.0, description=(
        "transformed band as a multiple of the passband width (2: twice it)"))
    num_delays: int = Field(64, description="delays the response is read at")
    max_delay_bandwidths: float = Field(6.0, description=(
        "last delay, in units of 1/B (B in MHz gives microseconds); the default covers the reflections of a "
        "filter of up to ~12 resonators at the default band"))
    taper: Literal["kaiser", "hann", "none"] = Field("kaiser", description=(
        "window over the band (``kaiser``: beta 6, the VNA's \"normal\" window; ``hann``; ``none``)"))
    complex_response: bool = Field(True, description="also give Re and Im of the normalised response")
    sweep: Literal["none", "s11-db", "complex"] = Field("none", description=(
        "also give the frequency-domain sweep: ``s11-db`` (|S11| dB), ``complex`` (dB, Re, Im of S11 and of S21, "
        "what ``s11-db`` gives with ``complex_s11`` and ``s21``) or ``none``"))
    screw_moves: bool = Field(False, description="also give the screw moves since the episode start")
    db_scale: float = Field(0.05, description="factor on dB values (-20 dB reads -1 at 0.05)")
    floor_db: float = Field(-80.0, description="lowest level of the time response, dB (deep nulls would read -300)")
