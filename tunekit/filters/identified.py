"""An identified screw model and the domain randomisation around it, as options of ``coupling-matrix``.

A *twin* is a ``coupling-matrix`` filter whose screws were measured on a real unit
(``tunekit identify``, ``tunekit.procedures.identification``) instead of built from ``sensitivity``,
``leakage``, ``loading`` and ``nonlinearity``:

- ``screw_derivatives`` ``(m, N+2, N+2)``: ``D_k``, the matrix change per screw unit of screw k at
  ``z_k = 0``, on every entry it touches (its own target, the neighbouring couplings it leaks into,
  the resonators a coupling screw loads, and any cross-talk);
- ``screw_curvatures`` ``(m, N+2, N+2)``: ``Q_k``, the change of that rate per screw unit (the
  depth law: screw k moves the matrix at ``s_k (D_k + Q_k z_k)`` per unit at position ``z_k``);
  default ``nonlinearity * D_k``, the parametric law.

The matrix law is the one of ``tunekit.filters.screws`` unchanged. What identification leaves
uncertain is declared as a spread over manufactured units (each off at 0, so a filter without
them draws exactly the units it drew before):

- ``crosstalk_spread``: each unit scales the off-target part of every ``D_k`` and ``Q_k`` by
  ``exp(crosstalk_spread * N(0, 1))``, one draw per screw;
- ``curvature_spread``: each unit scales every ``Q_k`` by ``exp(curvature_spread * N(0, 1))``;
- ``q_spread``: each unit's resonators have ``Qu_k exp(q_spread * N(0, 1))``;
- ``delay_spread_ns``: each unit has a residual one-way delay ``delay_spread_ns * N(0, 1)`` ns at
  each port (what a calibration leaves), applied to its sweep as the bench's cable delay is
  (``tunekit.filters.bench``).

The screw-law scale (``sensitivity_spread``), the tuned positions (``offset_spread``), the
couplings (``coupling_error``, ``parasitic_coupling``) and the trace noise (``[filter.bench]
noise_db``) already have their parameters.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from tunekit.filters.screws import ScrewModel, hash_normal

# Manufacturing streams of their own (screws.py uses 1-3, designer.py 17); never renumber.
STREAM_CROSSTALK, STREAM_CURVATURE, STREAM_Q, STREAM_DELAY = 18, 19, 20, 21


def shape_problems(name: str, value, count: int, size: int, screw_names: list[str]) -> list[str]:
    """Why ``value`` is not ``count`` symmetric finite ``size x size`` matrices (empty if it is)."""
    if len(value) != count:
        return [f"filter.{name}: {len(value)} matrices, but the design has {count} screws ({', '.join(screw_names)}); "
                f"give one ({size} x {size}, rows S, 1..N, L) per screw"]
    problems = []
    for k, rows in enumerate(value):
        screw = screw_names[k]
        if len(rows) != size or any(len(row) != size for row in rows):
            shape = f"{len(rows)} rows of " + "/".join(sorted({str(len(r)) for r in rows}) or ["0"])
            problems.append(f"filter.{name}[{k}] (screw {screw}): {shape} values; a {size - 2}-resonator design needs "
                            f"{size} x {size}")
            continue
        array = np.asarray(rows, dtype=float)
        if not np.all(np.isfinite(array)):
            problems.append(f"filter.{name}[{k}] (screw {screw}): holds NaN or infinite values")
        elif not np.allclose(array, array.T, rtol=0, atol=1e-9 * max(1.0, float(np.abs(array).max()))):
            i, j = np.unravel_index(int(np.argmax(np.abs(array - array.T))), array.shape)
            problems.append(f"filter.{name}[{k}] (screw {screw}): not symmetric ([{i}][{j}] = {array[i, j]:g} but "
                            f"[{j}][{i}] = {array[j, i]:g}); a coupling matrix and its change are symmetric")
    return problems


def identified_screw_model(model: ScrewModel, derivatives, curvatures, nonlinearity: float) -> ScrewModel:
    """``model`` (names, targets, limits) with the identified ``D_k`` and ``Q_k`` (default ``nonlinearity * D_k``)."""
    derivative = np.asarray(derivatives, dtype=float)
    curvature = nonlinearity * derivative if curvatures is None else np.asarray(curvatures, dtype=float)
    return replace(model, derivative=derivative, curvature=curvature)


def identified_monotonic_problems(model: ScrewModel) -> list[str]:
    """Screws whose own entry would turn back within the travel: the rate ``D_k[t] + Q_k[t] z`` on its
    target entry ``t`` must keep one sign, and not vanish, at both limits (it is linear in ``z``)."""
    problems = []
    for k, (i, j) in enumerate(model.targets):
        d, q = float(model.derivative[k, i, j]), float(model.curvature[k, i, j])
        if d == 0.0:
            problems.append(f"filter.screw_derivatives[{k}] (screw {model.names[k]}): no change of its own entry "
                            f"M[{i}][{j}] at z = 0; a screw must move the entry it tunes")
            continue
        rates = (d + q * float(model.low[k]), d + q * float(model.high[k]))
        if min(r * math.copysign(1.0, d) for r in rates) <= 0.0:
            edge = float(model.low[k]) if rates[0] * d <= 0 else float(model.high[k])
            problems.append(
                f"filter.screw_curvatures[{k}] (screw {model.names[k]}): the rate on M[{i}][{j}], {d:g} + {q:g} z, "
                f"changes sign within the travel (at z = {edge:g}: {d + q * edge:.3g}), so the screw would turn back; "
                f"valid: |curvature| < {abs(d) / max(abs(float(model.low[k])), abs(float(model.high[k]))):.4g} on that entry")
    return problems


def off_target_part(model: ScrewModel) -> tuple[np.ndarray, np.ndarray]:
    """``(D_off, Q_off)`` ``(m, N+2, N+2)``: each screw's change with its own target entry zeroed (the cross-talk)."""
    d_off, q_off = model.derivative.copy(), model.curvature.copy()
    for k, (i, j) in enumerate(model.targets):
        d_off[k, i, j] = d_off[k, j, i] = 0.0
        q_off[k, i, j] = q_off[k, j, i] = 0.0
    return d_off, q_off


def spread_basis(model: ScrewModel, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(3m, (N+2)^2)`` stacked ``[D_off; Q_target; Q_off]`` for the per-unit cross-talk and curvature scales."""
    d_off, q_off = off_target_part(model)
    q_target = model.curvature - q_off
    m, size, _ = model.derivative.shape
    stacked = np.concatenate((d_off, q_target, q_off)).reshape(3 * m, size * size)
    return torch.as_tensor(stacked, dtype=dtype, device=device)


def spread_change(screws: torch.Tensor, units, basis: torch.Tensor, size: int) -> torch.Tensor:
    """``(n, N+2, N+2)`` what a unit's cross-talk scale ``c`` and curvature scale ``r`` add to ``M(z)``:
    ``sum_k (c_k - 1) d_k D_off,k + (r_k - 1) q_k Q_t,k + (r_k c_k - 1) q_k Q_off,k`` (``screws.screw_matrix``'s
    ``d``, ``q``)."""
    scale, tuned = units["sensitivity"], units["tuned_screws"]
    d = scale * (screws - tuned)
    q = 0.5 * scale * (screws * screws - tuned * tuned)
    c, r = units["crosstalk_scale"], units["curvature_scale"]
    coefficients = torch.cat(((c - 1.0) * d, (r - 1.0) * q, (r * c - 1.0) * q), dim=-1)
    return (coefficients @ basis).reshape(-1, size, size)


def draw_spreads(seeds: torch.Tensor, m: int, order: int, *, crosstalk_spread: float, curvature_spread: float,
                 q_spread: float, delay_spread_ns: float, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """The per-unit fields of the spreads that are on: ``crosstalk_scale`` and ``curvature_scale`` ``(n, m)``
    (both, when either is on), ``q_scale`` ``(n, N)``, ``delay_ns`` ``(n, 2)``."""
    out: dict[str, torch.Tensor] = {}
    if crosstalk_spread > 0 or curvature_spread > 0:
        out["crosstalk_scale"] = torch.exp(crosstalk_spread * hash_normal(seeds, STREAM_CROSSTALK, m)).to(dtype)
        out["curvature_scale"] = torch.exp(curvature_spread * hash_normal(seeds, STREAM_CURVATURE, m)).to(dtype)
    if q_spread > 0:
        out["q_scale"] = torch.exp(q_spread * hash_normal(seeds, STREAM_Q, order)).to(dtype)
    if delay_spread_ns > 0:
        out["delay_ns"] = (delay_spread_ns * hash_normal(seeds, STREAM_DELAY, 2)).to(dtype)
    return out


def apply_delay(s11: torch.Tensor, s21: torch.Tensor, s22: torch.Tensor, frequencies_mhz: torch.Tensor,
                delay_ns: torch.Tensor):
    """Traces ``(n, P)`` behind a one-way delay ``(n, 2)`` ns per port: ``S11 exp(-2j tau1 w)``,
    ``S22 exp(-2j tau2 w)``, ``S21 exp(-j (tau1 + tau2) w)``, ``w = 2 pi f``."""
    w = 2.0 * math.pi * frequencies_mhz.to(torch.float64) * 1e-3  # rad per ns
    tau = delay_ns.to(torch.float64)
    turn = lambda phase: torch.polar(torch.ones_like(phase), -phase).to(s11.dtype)  # noqa: E731
    return (s11 * turn(2.0 * tau[:, :1] * w), s21 * turn((tau[:, :1] + tau[:, 1:]) * w),
            s22 * turn(2.0 * tau[:, 1:] * w))
