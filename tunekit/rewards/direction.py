"""The paper's human-inspired term: does each point of the S11 curve move toward the spec line?"""

from __future__ import annotations

from typing import Any

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel
from tunekit.observations.window import Window, resolve_window
from tunekit.registry import validate_params
from tunekit.rewards.base import RewardTerm, Transition, cached_rows
from tunekit.rewards.params import Core, DirectionParams, Variant  # noqa: F401  (Variant, Core: re-exported)


class Direction(RewardTerm):
    """Wang & Ou (2022) r_direction: the vector field from the current S11 curve to the next one,
    compared with the field from the current curve to the spec line.

    **Points.** Each curve is cut to its central core and resampled to ``num_points`` points
    ``A_j = (f, S11_dB)``. With ``core = "dip"`` (default) the core is the span between the first
    and the last frequency where the curve lies below ``max - core_depth * (max - min)`` (half its
    depth by default), found to sub-grid precision, so the core travels with the curve: a pure
    horizontal shift of the curve moves every ``A_j`` horizontally by the shift. With
    ``core = "window"`` the core is a fixed frequency window (default the passband) and points
    correspond by frequency, so every vector is vertical. The target line is the spec line, S11 =
    -RL across the passband, resampled to the same number of points ``T_j``.

    **Vectors.** ``v_j = B_j - A_j`` (point j of the current curve to point j of the next),
    ``t_j = T_j - A_j`` (point j to point j of the target line), 2-D with frequency scaled by
    ``db_per_mhz`` (default RL / passband width, so moving across the whole passband weighs as much
    as the whole spec depth). ``cos a_j = v_j . t_j / (|v_j| |t_j|)``.

    **Formula.** The extracted paper text reads ``(1/n) sum_j (|v_j| / |t_j|) cos a_j``, its
    fraction bar lost. Our reading (``variant = "weighted"``, default): ``(|v_j|/|t_j|) cos a_j =
    v_j . t_j / |t_j|^2`` is the share of point j's remaining distance to the target covered in
    the right direction; with ``clip`` each share is clipped to [-1, 1] (overshooting the line counts
    as reaching it, which keeps the term in [-1, 1] and removes the reward for jumping back and
    forth across the line). ``variant = "share"`` computes that share exactly,
    ``(|t_j| - |t'_j|) / |t_j|`` with ``t'_j`` from the next point to the same target point (equal
    to ``weighted`` for small moves), clipped to [-1, 1]: a move and its reverse then never sum to
    a positive reward, while ``weighted`` with the dip core pays for some sideways wiggles (second
    order: 2-D ``t_j`` bends). ``variant = "cosine"`` is the paper's first form, ``(1/n) sum_j cos
    a_j``; ``variant = "projection"`` multiplies the cosine by the moving amount, ``|v_j| cos a_j``,
    another reading of "the moving amount of that point in the target direction" (in scaled dB).
    All variants divide by n, the number of points, so the term fades as the curve is tuned.

    **Points already under the line** (inside the passband and at or below -RL): ``t_j`` has no
    direction. Such a point scores 0 while its next point stays under the line, and counts as
    moving straight away from the target if it leaves (weighted, share, cosine: -1; projection:
    ``-|v_j|``), so dropping a point below the line and lifting it out again earns nothing.
    A point that does not move scores 0.

    **Horizontal shifts.** With the dip core, shifting the curve toward the passband gives
    horizontal ``v_j`` aligned with the horizontal part of ``t_j``: positive reward; away from it:
    negative. This is the case the paper's Figure 9 shows the Euclidean distance getting wrong.
    """

    Params = DirectionParams

    def __init__(self, **params: Any):
        p = validate_params(DirectionParams, params, self.key)
        variant, num_points, core, core_depth, window = p.variant, p.num_points, p.core, p.core_depth, p.window
        window_mhz, window_fraction, db_per_mhz, clip = p.window_mhz, p.window_fraction, p.db_per_mhz, p.clip
        if num_points < 2:
            raise TunekitError(f"{self.key}.num_points = {num_points}: need at least 2 points")
        if not 0.0 < core_depth <= 1.0:
            raise TunekitError(f"{self.key}.core_depth = {core_depth}: must lie in (0, 1]")
        if db_per_mhz is not None and db_per_mhz <= 0:
            raise TunekitError(f"{self.key}.db_per_mhz = {db_per_mhz}: must be > 0")
        self.variant = variant
        self.num_points = num_points
        self.core = core
        self.core_depth = core_depth
        self.window_name = window if window is not None else ("full" if core == "dip" else "passband")
        self.window_mhz = window_mhz
        self.window_fraction = window_fraction
        self.db_per_mhz = db_per_mhz
        self.clip = clip
        self._window: Window | None = None
        self._frequencies: torch.Tensor | None = None

    def setup(self, filter_model: FilterModel) -> None:
        self._resolve(filter_model.frequencies_mhz, filter_model.spec)

    def _resolve(self, frequencies_mhz: torch.Tensor, spec) -> Window:
        if frequencies_mhz is self._frequencies:
            return self._window
        if self._window is None or self._frequencies.shape != frequencies_mhz.shape \
                or self._frequencies.device != frequencies_mhz.device or not torch.equal(self._frequencies, frequencies_mhz):
            self._window = resolve_window(
                frequencies_mhz, spec, self.key, self.window_name, self.window_mhz, self.window_fraction
            )
            self._frequencies = frequencies_mhz
            self._fw = frequencies_mhz[self._window.index]
            steps = self._fw.diff()
            # A uniform grid (every VNA sweep we know) locates points by arithmetic, not searchsorted.
            self._uniform = bool(steps.numel() > 0 and (steps - steps.mean()).abs().max() <= 1e-3 * steps.mean().abs())
            u = torch.linspace(0.0, 1.0, self.num_points, device=frequencies_mhz.device, dtype=frequencies_mhz.dtype)
            self._u = u
            self._grid = torch.arange(self._window.num_points, device=frequencies_mhz.device)
        return self._window

    def points(self, s11_db: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Resampled core of ``(n, P)`` S11 dB curves: ``(n, N)`` frequencies (MHz) and ``(n, N)`` dB."""
        y = s11_db if self._window.num_points == s11_db.shape[1] else s11_db.index_select(1, self._window.index)
        fw = self._fw.to(y.dtype)
        u = self._u.to(y.dtype)
        W = fw.numel()
        if self.core == "window":
            q = (fw[0] + (fw[-1] - fw[0]) * u).expand(y.shape[0], -1)
            return q, _interp(fw, y, q, self._uniform)
        y_max, y_min = y.amax(dim=1, keepdim=True), y.amin(dim=1, keepdim=True)
        level = y_max - self.core_depth * (y_max - y_min)
        # First and last point below the level (the minimum always is): float multiply-and-max
        # reductions, several times faster on CPU than where/argmax over the same (n, W) grid.
        below = (y <= level).to(y.dtype)
        grid = self._grid.to(y.device, y.dtype)
        last = (below * grid).amax(dim=1, keepdim=True).long()
        first = (W - 1) - (below * grid.flip(0)).amax(dim=1, keepdim=True).long()
        c1 = _crossing(fw, y, level, first - 1, first)
        c2 = _crossing(fw, y, level, last + 1, last)
        q = c1 + (c2 - c1) * u
        return q, _interp(fw, y, q, self._uniform)

    def _cached_points(self, sweep) -> tuple[torch.Tensor, torch.Tensor]:
        key = f"direction/{self.core}/{self.core_depth}/{self.num_points}/{self._window.start_mhz}/{self._window.stop_mhz}"
        stacked = cached_rows(sweep, key, lambda s11_db: torch.stack(self.points(s11_db), dim=-1))
        return stacked[..., 0], stacked[..., 1]

    def __call__(self, transition: Transition) -> torch.Tensor:
        spec = transition.spec
        self._resolve(transition.frequencies_mhz, spec)
        f_a, y_a = self._cached_points(transition.before)
        f_b, y_b = self._cached_points(transition.after)
        f1, f2 = spec.passband_mhz
        line = -spec.return_loss_db
        k = self.db_per_mhz if self.db_per_mhz is not None else spec.return_loss_db / (f2 - f1)
        if self.core == "dip":
            target_f = f1 + (f2 - f1) * self._u.to(y_a.dtype)
        else:
            target_f = f_a
        vx, vy = (f_b - f_a) * k, y_b - y_a
        tx, ty = (target_f - f_a) * k, line - y_a
        done = (y_a <= line) & (f_a >= f1) & (f_a <= f2)  # already under the line: t_j has no direction
        stays = (y_b <= line) & (f_b >= f1) & (f_b <= f2)
        v_len = torch.sqrt(vx * vx + vy * vy)
        t_len = torch.sqrt(tx * tx + ty * ty)
        tiny = torch.finfo(y_a.dtype).tiny
        leave = torch.full_like(v_len, -1.0)
        if self.variant == "share":
            t_next = torch.sqrt(((target_f - f_b) * k).square() + (line - y_b).square())
            t_next = torch.where(stays, torch.zeros_like(t_next), t_next)
            score = ((t_len - t_next) / t_len.clamp_min(tiny)).clamp(-1.0, 1.0)
        else:
            dot = vx * tx + vy * ty
            if self.variant == "weighted":
                score = dot / (t_len * t_len).clamp_min(tiny)
                if self.clip:
                    score = score.clamp(-1.0, 1.0)
            elif self.variant == "cosine":
                score = dot / (v_len * t_len).clamp_min(tiny)
            else:  # projection
                score = dot / t_len.clamp_min(tiny)
                leave = -v_len
        zero = torch.zeros_like(score)
        score = torch.where(v_len > 0, score, zero)
        score = torch.where(done, torch.where(stays, zero, leave), score)
        return score.mean(dim=1)


def _crossing(fw: torch.Tensor, y: torch.Tensor, level: torch.Tensor, outside: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """``(n, 1)`` frequency where the curve crosses ``level`` between grid points ``outside`` (above the
    level) and ``inside`` (at or below it); the grid edge when ``outside`` falls off the window."""
    W = fw.numel()
    off = (outside < 0) | (outside >= W)
    o = outside.clamp(0, W - 1)
    y_o, y_i = y.gather(1, o), y.gather(1, inside)
    f_o, f_i = fw[o], fw[inside]
    drop = y_o - y_i
    frac = torch.where(drop > 0, (y_o - level) / torch.where(drop > 0, drop, torch.ones_like(drop)), torch.ones_like(drop))
    return torch.where(off, f_i, f_o + frac.clamp(0.0, 1.0) * (f_i - f_o))


def _interp(fw: torch.Tensor, y: torch.Tensor, q: torch.Tensor, uniform: bool = False) -> torch.Tensor:
    """Linear interpolation of ``(n, W)`` curves on the ascending grid ``fw`` at ``(n, N)`` frequencies."""
    W = fw.numel()
    if uniform:
        x = (q - fw[0]) * ((W - 1) / (fw[-1] - fw[0]))
        lo = x.floor().clamp(0, W - 2).long()
        w = (x - lo).clamp(0.0, 1.0)
        y_lo, y_hi = y.gather(1, lo), y.gather(1, lo + 1)
        return y_lo + w * (y_hi - y_lo)
    hi = torch.searchsorted(fw, q.contiguous()).clamp(1, W - 1)
    lo = hi - 1
    f_lo, f_hi = fw[lo], fw[hi]
    w = ((q - f_lo) / (f_hi - f_lo)).clamp(0.0, 1.0)
    y_lo, y_hi = y.gather(1, lo), y.gather(1, hi)
    return y_lo + w * (y_hi - y_lo)
