"""The paper's human-inspired term: does each point of the S11 curve move toward the spec line?"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel
from tunekit.filters.response import small_batch_numpy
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
            self._numpy_cache = {}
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

    def _stacked_points(self, s11_db: torch.Tensor) -> torch.Tensor:
        """``(n, N, 2)`` the resampled core's frequencies and dB (``points``), what the row cache holds."""
        if small_batch_numpy(s11_db.shape[0], s11_db.device) and not s11_db.requires_grad:
            return torch.from_numpy(np.stack(self._points_numpy(s11_db.numpy()), axis=-1))
        return torch.stack(self.points(s11_db), dim=-1)

    def _cached_points(self, sweep) -> tuple[torch.Tensor, torch.Tensor]:
        key = self.__dict__.get("_cache_key")
        if key is None or key[0] is not self._window:
            key = self._cache_key = (self._window, f"direction/{self.core}/{self.core_depth}/{self.num_points}/"
                                                   f"{self._window.start_mhz}/{self._window.stop_mhz}")
        key = key[1]
        stacked = cached_rows(sweep, key, self._stacked_points)
        return stacked[..., 0], stacked[..., 1]

    def __call__(self, transition: Transition) -> torch.Tensor:
        spec = transition.spec
        self._resolve(transition.frequencies_mhz, spec)
        f_a, y_a = self._cached_points(transition.before)
        f_b, y_b = self._cached_points(transition.after)
        if small_batch_numpy(y_b.shape[0], y_b.device) and not (y_a.requires_grad or y_b.requires_grad):
            return self._score_numpy(spec, f_a.numpy(), y_a.numpy(), f_b.numpy(), y_b.numpy())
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

    # -- the numpy twins (a few CPU rows inside ``tunekit.filters.response.small_batches``) ----------
    # The same operations in the same order and dtype as ``points`` and ``__call__``, so the same bits:
    # numpy and torch round + - * / alike (and float32 meets a Python float as float32 in both); the
    # square roots and the closing mean stay torch's (its vectorised float sqrt is not numpy's, its
    # sums add in another order), called on arrays of the shapes the torch path has.

    def _points_numpy(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``points`` on ``(n, P)`` float numpy curves."""
        if self._window.num_points != y.shape[1]:
            y = y[:, self._window.index.numpy()]
        fw, u, grid, _ = self._numpy_grid(y.dtype)
        W = fw.shape[0]
        if self.core == "window":
            q = np.broadcast_to(fw[0] + (fw[-1] - fw[0]) * u, (y.shape[0], u.shape[0]))
            return q, _interp_numpy(fw, y, q, self._uniform)
        y_max, y_min = y.max(axis=1, keepdims=True), y.min(axis=1, keepdims=True)
        level = y_max - self.core_depth * (y_max - y_min)
        below = (y <= level).astype(y.dtype)
        last = (below * grid).max(axis=1, keepdims=True).astype(np.int64)
        first = (W - 1) - (below * grid[::-1]).max(axis=1, keepdims=True).astype(np.int64)
        # both crossings in one go: every operation of ``_crossing`` is exact, elementwise
        outside, inside = np.concatenate((first - 1, last + 1), axis=1), np.concatenate((first, last), axis=1)
        c = _crossing_numpy(fw, y, level, outside, inside)
        c1, c2 = c[:, :1], c[:, 1:]
        q = c1 + (c2 - c1) * u
        return q, _interp_numpy(fw, y, q, self._uniform)

    def _numpy_grid(self, dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
        """The window's frequencies, the resampling fractions and the point indices, numpy in
        ``dtype``, and the dtype's ``tiny``."""
        cache = self.__dict__.setdefault("_numpy_cache", {})  # emptied by ``_resolve`` with a new window
        entry = cache.get(dtype)
        if entry is None:
            target = torch.from_numpy(np.empty(0, dtype)).dtype
            arrays = tuple(t.detach().cpu().to(target).numpy() for t in (self._fw, self._u, self._grid))
            entry = cache[dtype] = (*arrays, dtype.type(torch.finfo(target).tiny))
        return entry

    def _score_numpy(self, spec, f_a: np.ndarray, y_a: np.ndarray, f_b: np.ndarray, y_b: np.ndarray) -> torch.Tensor:
        """``__call__``'s score from numpy points (``(n, N)`` each)."""
        f1, f2 = spec.passband_mhz
        line = -spec.return_loss_db
        k = self.db_per_mhz if self.db_per_mhz is not None else spec.return_loss_db / (f2 - f1)
        _, u, _, tiny = self._numpy_grid(y_a.dtype)
        target_f = f1 + (f2 - f1) * u if self.core == "dip" else f_a
        vx, vy = (f_b - f_a) * k, y_b - y_a
        tx, ty = (target_f - f_a) * k, line - y_a
        done = (y_a <= line) & (f_a >= f1) & (f_a <= f2)
        stays = (y_b <= line) & (f_b >= f1) & (f_b <= f2)
        v_len = _sqrt(vx * vx + vy * vy)
        t_len = _sqrt(tx * tx + ty * ty)
        if self.variant == "share":
            dx, dy = (target_f - f_b) * k, line - y_b
            t_next = np.where(stays, 0.0, _sqrt(dx * dx + dy * dy))
            score = _clamp((t_len - t_next) / np.maximum(t_len, tiny), -1.0, 1.0)
        else:
            dot = vx * tx + vy * ty
            if self.variant == "weighted":
                score = dot / np.maximum(t_len * t_len, tiny)
                if self.clip:
                    score = _clamp(score, -1.0, 1.0)
            elif self.variant == "cosine":
                score = dot / np.maximum(v_len * t_len, tiny)
            else:  # projection
                score = dot / np.maximum(t_len, tiny)
        # where(v_len > 0, score, 0), then where(done, where(stays, 0, leave), score), on this fresh array
        score = np.ascontiguousarray(score, dtype=y_a.dtype)
        np.copyto(score, 0.0, where=~(v_len > 0))
        np.copyto(score, -v_len if self.variant == "projection" else -1.0, where=done & ~stays)
        np.copyto(score, 0.0, where=done & stays)
        return torch.from_numpy(score).mean(dim=1)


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


def _sqrt(x: np.ndarray) -> np.ndarray:
    """torch's square root of a contiguous numpy array (its vectorised float sqrt rounds unlike numpy's)."""
    return torch.sqrt(torch.from_numpy(x)).numpy()


def _clamp(x: np.ndarray, low, high) -> np.ndarray:
    """``torch.clamp``: ``min(max(x, low), high)``, NaN kept (``np.clip`` less its Python overhead)."""
    out = np.maximum(x, low)
    return np.minimum(out, high, out=out)


def _rows(n: int) -> np.ndarray:
    """``(n, 1)`` row numbers, to gather one index array per row (``torch.gather`` along dim 1)."""
    rows = _ROWS.get(n)
    if rows is None:
        rows = _ROWS[n] = np.arange(n)[:, None]
    return rows


_ROWS: dict[int, np.ndarray] = {}


def _crossing_numpy(fw: np.ndarray, y: np.ndarray, level: np.ndarray, outside: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """``_crossing`` in numpy."""
    W = fw.shape[0]
    off = (outside < 0) | (outside >= W)
    o = _clamp(outside, 0, W - 1)
    rows = _rows(y.shape[0])
    y_o, y_i = y[rows, o], y[rows, inside]
    f_o, f_i = fw[o], fw[inside]
    drop = y_o - y_i
    not_positive = ~(drop > 0)
    np.copyto(drop, 1.0, where=not_positive)  # where(drop > 0, drop, 1), in place: drop is fresh
    frac = (y_o - level) / drop
    np.copyto(frac, 1.0, where=not_positive)
    out = f_o + _clamp(frac, 0.0, 1.0) * (f_i - f_o)
    np.copyto(out, f_i, where=off)
    return out


def _interp_numpy(fw: np.ndarray, y: np.ndarray, q: np.ndarray, uniform: bool = False) -> np.ndarray:
    """``_interp`` in numpy."""
    W = fw.shape[0]
    rows = _rows(y.shape[0])
    if uniform:
        # torch's ``int / tensor`` is ``reciprocal(tensor) * int``: two roundings, kept here
        x = (q - fw[0]) * ((fw.dtype.type(1.0) / (fw[-1] - fw[0])) * (W - 1))
        lo = _clamp(np.floor(x), 0, W - 2).astype(np.int64)
        w = _clamp(x - lo.astype(x.dtype), 0.0, 1.0)  # torch computes float - long in the float
        y_lo, y_hi = y[rows, lo], y[rows, lo + 1]
        return y_lo + w * (y_hi - y_lo)
    hi = _clamp(np.searchsorted(fw, q.ravel()).reshape(q.shape), 1, W - 1)
    lo = hi - 1
    f_lo, f_hi = fw[lo], fw[hi]
    w = _clamp((q - f_lo) / (f_hi - f_lo), 0.0, 1.0)
    y_lo, y_hi = y[rows, lo], y[rows, hi]
    return y_lo + w * (y_hi - y_lo)
