"""Raw measured curves as features: |S11| in dB over a window, optionally more of the sweep."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Sweep, db
from tunekit.observations.base import Observation
from tunekit.observations.params import S11DbParams
from tunekit.observations.window import Window, resolve_window
from tunekit.registry import validate_params

if TYPE_CHECKING:
    from tensordict import TensorDict


class S11Db(Observation):
    """|S11| in dB over a frequency window, as a technician sees it on the VNA.

    Features, in this order: ``db_scale * S11 dB`` on the window's points; with ``complex_s11`` the
    real and imaginary parts of S11; with ``s21`` the same for S21; with ``screw_moves`` the screw
    positions relative to the episode start (normalised screw units), the only screw knowledge a
    real robot has.

    Keyword parameters: the fields of ``S11DbParams`` (``tunekit list observation`` shows them).
    """

    Params = S11DbParams

    def __init__(self, **params: Any):
        p = validate_params(S11DbParams, params, self.key)
        self.window_name = p.window
        self.window_mhz = p.window_mhz
        self.window_fraction = p.window_fraction
        self.complex_s11 = p.complex_s11
        self.reads_phase = p.complex_s11
        self.s21 = p.s21
        self.screw_moves = p.screw_moves
        self.db_scale = p.db_scale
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
