"""Frequency windows: which part of a sweep an observation or a reward term looks at."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import Spec
from tunekit.observations.params import WindowName


@dataclass(frozen=True)
class Window:
    """A resolved window over one sweep's frequency grid.

    Attributes:
        start_mhz: lower edge, MHz.
        stop_mhz: upper edge, MHz.
        index: ``(W,)`` int64 indices of the sweep points inside the window.
    """

    start_mhz: float
    stop_mhz: float
    index: torch.Tensor

    @property
    def num_points(self) -> int:
        return int(self.index.numel())


def resolve_window(
    frequencies_mhz: torch.Tensor,
    spec: Spec | None,
    key: str,
    window: WindowName = "full",
    window_mhz: tuple[float, float] | None = None,
    window_fraction: tuple[float, float] | None = None,
    min_points: int = 2,
) -> Window:
    """Turn the three ways of naming a window into sweep indices, or raise naming the recipe key.

    Args:
        frequencies_mhz: ``(P,)`` ascending sweep frequencies, MHz.
        spec: the filter's spec (for ``window = "passband"``).
        key: recipe path of the component, e.g. ``observation`` or ``reward.direction``.
        window: ``full`` sweep or the spec's ``passband``; used when the other two are None.
        window_mhz: ``(start, stop)`` in MHz; must lie inside the sweep.
        window_fraction: ``(start, stop)`` as fractions of the sweep span, 0 = first point, 1 = last.
        min_points: fewest sweep points the window must hold.
    """
    f = frequencies_mhz.detach().to("cpu", torch.float64)
    f_lo, f_hi = float(f[0]), float(f[-1])
    span = f_hi - f_lo
    tol = 1e-9 * max(abs(f_lo), abs(f_hi), 1.0)
    sweep_text = f"the sweep runs {f_lo:g}-{f_hi:g} MHz ({f.numel()} points)"
    if window_mhz is not None and window_fraction is not None:
        raise TunekitError(f"{key}.window_mhz and {key}.window_fraction are both set; give one of them")
    if window_mhz is not None:
        name = f"{key}.window_mhz"
        lo, hi = (float(v) for v in window_mhz)
        if not hi > lo:
            raise TunekitError(f"{name} = {list(window_mhz)}: the upper edge must exceed the lower")
        if lo < f_lo - tol or hi > f_hi + tol:
            raise TunekitError(
                f"{name} = {list(window_mhz)} lies outside the sweep: {sweep_text}; "
                f"choose edges within [{f_lo:g}, {f_hi:g}] MHz"
            )
    elif window_fraction is not None:
        name = f"{key}.window_fraction"
        a, b = (float(v) for v in window_fraction)
        if not (0.0 <= a < b <= 1.0):
            raise TunekitError(f"{name} = {list(window_fraction)}: need 0 <= start < stop <= 1 (fractions of the sweep span)")
        lo, hi = f_lo + a * span, f_lo + b * span
    elif window == "full":
        name = f"{key}.window"
        lo, hi = f_lo, f_hi
    elif window == "passband":
        name = f"{key}.window"
        if spec is None:
            raise TunekitError(f"{name} = 'passband' needs the filter's spec")
        lo, hi = (float(v) for v in spec.passband_mhz)
        if lo < f_lo - tol or hi > f_hi + tol:
            raise TunekitError(f"{name} = 'passband': the passband {lo:g}-{hi:g} MHz is not inside the sweep; {sweep_text}")
    else:
        raise TunekitError(f"{key}.window = {window!r}: valid windows are 'full' and 'passband'")
    inside = (f >= lo - tol) & (f <= hi + tol)
    index = inside.nonzero().squeeze(1)
    if index.numel() < min_points:
        raise TunekitError(
            f"{name}: the window {lo:g}-{hi:g} MHz holds {index.numel()} sweep points, fewer than the {min_points} needed; {sweep_text}"
        )
    return Window(lo, hi, index.to(frequencies_mhz.device))
