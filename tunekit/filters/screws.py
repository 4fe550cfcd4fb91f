"""From screw positions to the coupling matrix, and the seeded manufacturing of individual units.

A screw's bite depends on how deep it is, not on where a unit happens to be tuned: screw k of a
unit moves the matrix at the rate ``s_k D_k (1 + nonlinearity * z_k)`` per screw unit at position
``z_k`` (a deeper screw bites harder, and a retracted one less). Integrated from the unit's tuned
positions ``z*`` this gives (``docs/physics.md``, section "Screw model")::

    M(z) = M_ideal + dM + sum_k d_k D_k + sum_k q_k Q_k,
    d_k = s_k (z_k - z*_k),   q_k = 0.5 s_k (z_k^2 - z*_k^2),   Q_k = nonlinearity * D_k

with ``s`` the unit's per-screw sensitivity scale and ``dM`` a small coupling error. It is the
quadratic ``M0 + dM + sum z_k D'_k + 0.5 sum z_k^2 Q'_k`` with per-unit ``M0``, ``D' = s D`` and
``Q' = s Q``; writing it around ``z*`` makes ``M(z*) = M_ideal + dM`` exact, so ``z*`` *is*
where the unit is tuned. Every screw is monotonic over its travel exactly when
``1 + nonlinearity * z > 0`` at both of its limits (``monotonic_problems``). Both sums are one
matrix product with the stacked ``(2m, (N+2)^2)`` basis ``[D; Q]``.

Screw shapes ``D_k`` (the matrix change per screw unit):

- resonator screw k: ``+sensitivity`` on ``M[k, k]`` (a deeper screw lowers the resonance,
  ``lam = -M[k, k]``), and ``leakage * sensitivity`` taken off the magnitude of every coupling the
  resonator has (the field the screw pulls towards itself is missing at the irises);
- coupling screw (i, j): ``+coupling_sensitivity`` on ``|M[i, j]|`` and
  ``loading * coupling_sensitivity`` on ``M[i, i]`` and ``M[j, j]`` (it loads both resonators).

Units are drawn from their integer seeds with a counter-based hash, so ``units(seeds)`` is one
batched integer computation, the same unit for the same seed whatever else is in the batch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from tensordict import TensorDict

_MASK32 = 0xFFFFFFFF


@dataclass(frozen=True)
class ScrewModel:
    """The screws of one filter design (float64 numpy; moved to torch by the filter model).

    Attributes:
        names: ``m`` screw names: ``R1``.. for resonators, ``C1-2``.. for couplings.
        targets: ``m`` matrix entries ``(i, j)`` each screw mainly moves (``i == j`` for resonators).
        derivative: ``(m, N+2, N+2)`` ``D_k``, matrix change per screw unit.
        curvature: ``(m, N+2, N+2)`` ``Q_k = nonlinearity * D_k``, per screw unit squared.
        low: ``(m,)`` lower limits, normalised screw units.
        high: ``(m,)`` upper limits.
    """

    names: list[str]
    targets: list[tuple[int, int]]
    derivative: np.ndarray
    curvature: np.ndarray
    low: np.ndarray
    high: np.ndarray
    nonlinearity: float = 0.0

    @property
    def num_screws(self) -> int:
        return len(self.names)

    @property
    def num_resonator_screws(self) -> int:
        return sum(1 for i, j in self.targets if i == j)


def inner_couplings(matrix: np.ndarray) -> list[tuple[int, int]]:
    """Nonzero couplings between two resonators ``(i, j)``, ``1 <= i < j <= N``, row by row."""
    size = matrix.shape[0]
    return [(i, j) for i in range(1, size - 1) for j in range(i + 1, size - 1) if matrix[i, j] != 0.0]


def build_screw_model(
    ideal: np.ndarray,
    *,
    coupling_screws: bool,
    sensitivity: float,
    leakage: float,
    coupling_sensitivity: float,
    loading: float,
    nonlinearity: float,
    limits: list[tuple[float, float]],
) -> ScrewModel:
    """Screws for the design ``ideal``: one per resonator, then one per inner coupling if asked."""
    size = ideal.shape[0]
    order = size - 2
    names, targets, shapes = [], [], []
    for k in range(1, order + 1):
        d = np.zeros((size, size))
        d[k, k] = sensitivity
        for j in np.flatnonzero(ideal[k]):
            if j != k:
                d[k, j] = d[j, k] = -leakage * sensitivity * math.copysign(1.0, ideal[k, j])
        names.append(f"R{k}")
        targets.append((k, k))
        shapes.append(d)
    if coupling_screws:
        for i, j in inner_couplings(ideal):
            d = np.zeros((size, size))
            d[i, j] = d[j, i] = coupling_sensitivity * math.copysign(1.0, ideal[i, j])
            d[i, i] = d[j, j] = loading * coupling_sensitivity
            names.append(f"C{i}-{j}")
            targets.append((i, j))
            shapes.append(d)
    derivative = np.stack(shapes)
    if len(limits) != len(names):
        raise ValueError(f"{len(limits)} screw limits for {len(names)} screws")
    low = np.array([lo for lo, _ in limits], dtype=float)
    high = np.array([hi for _, hi in limits], dtype=float)
    return ScrewModel(names, targets, derivative, nonlinearity * derivative, low, high, nonlinearity)


def monotonic_problems(nonlinearity: float, low: np.ndarray, high: np.ndarray) -> list[str]:
    """Why some screw would turn its matrix change back within its travel (empty if none would).

    A screw's rate ``1 + nonlinearity * z`` must stay positive over ``[low, high]``; being linear in
    ``z`` it does exactly when it is positive at both limits, i.e. ``|nonlinearity| < 1 / z_max``
    with ``z_max`` the limit on the side the sign of ``nonlinearity`` makes weaker.
    """
    edge = float(np.min(low)) if nonlinearity > 0 else float(np.max(high))
    if 1.0 + nonlinearity * edge > 0.0:
        return []
    bound = 1.0 / abs(edge)
    return [
        f"filter.nonlinearity: {nonlinearity:g} turns a screw back within its travel (its rate "
        f"1 + nonlinearity * z reaches {1.0 + nonlinearity * edge:.3g} at z = {edge:g}, so two positions give "
        f"the same matrix); with these screw limits the valid range is -{bound:.4g} < nonlinearity < {bound:.4g}"
    ]


def screw_basis(model: ScrewModel, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(2m, (N+2)^2)`` stacked ``[D; Q]``, flattened, for the one-product matrix update."""
    m, size, _ = model.derivative.shape
    stacked = np.concatenate((model.derivative, model.curvature)).reshape(2 * m, size * size)
    return torch.as_tensor(stacked, dtype=dtype, device=device)


def screw_matrix(
    screws: torch.Tensor, units: TensorDict | Mapping[str, torch.Tensor], ideal: torch.Tensor, basis: torch.Tensor
) -> torch.Tensor:
    """``(n, N+2, N+2)`` matrices of units at ``(n, m)`` screw positions (the module's ``M(z)``).

    Args:
        screws: ``(n, m)`` normalised positions.
        units: batch ``(n,)`` with ``tuned_screws`` ``(n, m)``, ``sensitivity`` ``(n, m)`` and
            ``coupling_error`` ``(n, N+2, N+2)``.
        ideal: ``(N+2, N+2)`` the synthesised matrix.
        basis: ``screw_basis`` of the screw model.
    """
    scale, tuned = units["sensitivity"], units["tuned_screws"]
    d = scale * (screws - tuned)  # (n, m)
    q = 0.5 * scale * (screws * screws - tuned * tuned)  # (n, m)
    coefficients = torch.cat((d, q), dim=-1)  # (n, 2m)
    size = ideal.shape[-1]
    change = (coefficients @ basis).reshape(-1, size, size)
    return ideal + units["coupling_error"] + change


# -- seeded individuals ----------------------------------------------------------------------


def _mul32(x: torch.Tensor, constant: int) -> torch.Tensor:
    """``x * constant mod 2^32`` for ``x`` in ``[0, 2^32)`` held in int64, without overflow."""
    low, high = constant & 0xFFFF, constant >> 16
    return (x * low + (((x * high) & 0xFFFF) << 16)) & _MASK32


def _mix32(h: torch.Tensor) -> torch.Tensor:
    """MurmurHash3's 32-bit finaliser: every input bit flips about half the output bits."""
    h = h ^ (h >> 16)
    h = _mul32(h, 0x85EBCA6B)
    h = h ^ (h >> 13)
    h = _mul32(h, 0xC2B2AE35)
    return h ^ (h >> 16)


def hash_uniform(seeds: torch.Tensor, stream: int, count: int) -> torch.Tensor:
    """``(n, count)`` float64 uniforms in (0, 1), a pure function of ``(seed, stream, index)``.

    Args:
        seeds: ``(n,)`` int64 unit seeds (any value, negative included).
        stream: which quantity is drawn (each gets its own independent numbers).
        count: numbers per seed.
    """
    seeds = seeds.to(torch.int64)
    seed_low = (seeds & _MASK32)[:, None]
    seed_high = ((seeds >> 32) & _MASK32)[:, None]
    index = torch.arange(count, dtype=torch.int64, device=seeds.device)[None, :]
    h = _mix32(_mul32(index, 0x9E3779B1) ^ ((stream * 0x632BE5AB + 0x5BD1E995) & _MASK32))
    h = _mix32(h ^ seed_low)
    h = _mix32(((h + 0x27D4EB2F) & _MASK32) ^ seed_high)
    return (h.to(torch.float64) + 0.5) / 4294967296.0


def hash_normal(seeds: torch.Tensor, stream: int, count: int) -> torch.Tensor:
    """``(n, count)`` float64 standard normals (Box-Muller on two hashed uniform streams)."""
    u1 = hash_uniform(seeds, 2 * stream, count)
    u2 = hash_uniform(seeds, 2 * stream + 1, count)
    return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * math.pi * u2)


# Streams of the manufacturing draws; never renumber, or every unit seed changes meaning.
_STREAM_OFFSET, _STREAM_SENSITIVITY, _STREAM_COUPLING = 1, 2, 3


def manufacture(
    seeds: torch.Tensor,
    ideal: np.ndarray,
    model: ScrewModel,
    *,
    offset_spread: float,
    sensitivity_spread: float,
    coupling_error: float,
    tuned_margin: float,
    dtype: torch.dtype,
    device: torch.device,
) -> dict[str, torch.Tensor]:
    """The fields of the units of the design with these seeds, each with leading dim ``n`` (the
    filter model wraps them into its ``units`` TensorDict).

    Fields:
        seed: ``(n,)`` int64.
        tuned_screws: ``(n, m)`` ``z*``, normal with std ``offset_spread`` screw units, kept at
            least ``tuned_margin`` inside each screw's limits.
        sensitivity: ``(n, m)`` ``exp(sensitivity_spread * normal)``.
        coupling_error: ``(n, N+2, N+2)`` symmetric, ``coupling_error * |M_ij| * normal`` on each
            coupling of the design (zero elsewhere, and on the diagonal: a resonator's frequency
            error is a screw offset).
    """
    seeds = torch.as_tensor(seeds, dtype=torch.int64).reshape(-1).to(device)
    n, m = seeds.shape[0], model.num_screws
    size = ideal.shape[0]
    # A range narrower than twice the margin keeps the tuned point at its middle.
    middle = 0.5 * (model.low + model.high)
    low = torch.as_tensor(np.minimum(model.low + tuned_margin, middle), dtype=torch.float64, device=device)
    high = torch.as_tensor(np.maximum(model.high - tuned_margin, middle), dtype=torch.float64, device=device)
    offsets = offset_spread * hash_normal(seeds, _STREAM_OFFSET, m)
    tuned = torch.minimum(torch.maximum(offsets, low), high)
    sensitivity = torch.exp(sensitivity_spread * hash_normal(seeds, _STREAM_SENSITIVITY, m))

    rows, cols = np.triu_indices(size, k=1)
    keep = ideal[rows, cols] != 0.0
    rows, cols = rows[keep], cols[keep]
    magnitude = torch.as_tensor(np.abs(ideal[rows, cols]), dtype=torch.float64, device=device)
    errors = coupling_error * magnitude * hash_normal(seeds, _STREAM_COUPLING, len(rows))
    delta = torch.zeros(n, size, size, dtype=torch.float64, device=device)
    r = torch.as_tensor(rows, device=device)
    c = torch.as_tensor(cols, device=device)
    delta[:, r, c] = errors
    delta[:, c, r] = errors
    return {
        "seed": seeds,
        "tuned_screws": tuned.to(dtype),
        "sensitivity": sensitivity.to(dtype),
        "coupling_error": delta.to(dtype),
    }
