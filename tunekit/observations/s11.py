"""Raw measured curves as features: |S11| in dB over a window, optionally more of the sweep."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import torch
from pydantic import Field

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Sweep, db
from tunekit.observations.base import Observation
from tunekit.observations.window import Window, WindowName, resolve_window

if TYPE_CHECKING:
    from tensordict import TensorDict


class S11Db(Observation):
    """|S11| in dB over a frequency window, as a technician sees it on the VNA.

    Features, in this order: ``db_scale * S11 dB`` on the window's points; with ``complex_s11`` the
    real and imaginary parts of S11; with ``s21`` the same for S21; with ``screw_moves`` the screw
    positions relative to the episode start (normalised screw units), the only screw knowledge a
    real robot has.
    """

    def __init__(
        self,
        window: Annotated[WindowName, Field(description=(
            "``full`` sweep or the spec's ``passband``; ignored when window_mhz or window_fraction is set"))] = "full",
        window_mhz: Annotated[tuple[float, float] | None, Field(description=(
            "``[start, stop]`` window in MHz, inside the sweep"))] = None,
        window_fraction: Annotated[tuple[float, float] | None, Field(description=(
            "``[start, stop]`` window as fractions of the sweep span (``[0.25, 0.75]`` is the central half)"))] = None,
        complex_s11: Annotated[bool, Field(description="also give Re and Im of S11 on the window")] = False,
        s21: Annotated[bool, Field(description=(
            "also give S21 (dB, and Re/Im with complex_s11); the filter model must measure S21"))] = False,
        screw_moves: Annotated[bool, Field(description=(
            "also give the screw moves since the episode start (off by default)"))] = False,
        db_scale: Annotated[float, Field(description=(
            "factor on dB values, so that -20 dB reads -1 at the default 0.05"))] = 0.05,
    ):
        self.window_name = window
        self.window_mhz = window_mhz
        self.window_fraction = window_fraction
        self.complex_s11 = complex_s11
        self.reads_phase = complex_s11
        self.s21 = s21
        self.screw_moves = screw_moves
        self.db_scale = db_scale
        self.window: Window | None = None
        self.num_screws = 0

    def setup(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> None:
        self.window = resolve_window(
            filter_model.frequencies_mhz, filter_model.spec, self.key,
            self.window_name, self.window_mhz, self.window_fraction,
        )
        self.num_screws = filter_model.num_screws
        per_curve = 3 if self.complex_s11 else 1
        self.dim = self.window.num_points * per_curve * (2 if self.s21 else 1) + (self.num_screws if self.screw_moves else 0)

    def _window_for(self, sweep: Sweep) -> Window:
        if self.window is None:  # used without an env, e.g. on hand-made sweeps
            self.window = resolve_window(sweep.frequencies_mhz, None, self.key, self.window_name, self.window_mhz, self.window_fraction)
        return self.window

    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        index = self._window_for(sweep).index
        parts = [sweep.s11_db()[:, index] * self.db_scale]
        if self.complex_s11:
            s = sweep.s11[:, index]
            parts += [s.real, s.imag]
        if self.s21:
            if sweep.s21 is None:
                raise TunekitError(f"{self.key}.s21 = true, but the filter model gives no S21; set it to false")
            s = sweep.s21[:, index]
            parts.append(db(s) * self.db_scale)
            if self.complex_s11:
                parts += [s.real, s.imag]
        if self.screw_moves:
            parts.append(screw_moves.to(parts[0].dtype))
        return torch.cat(parts, dim=1)
