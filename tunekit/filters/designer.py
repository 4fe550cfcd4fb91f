"""Physics a filter designer needs beyond the plain coupling matrix, as options of ``coupling-matrix``.

- **Per-resonator unloaded Q**: ``G = diag(0, g_1, ..., g_N, 0)``, ``g_k = 1 / (FBW Qu_k)``
  (``resonator_losses``); the response takes the ``eig`` path (``tunekit.filters.response``).
- **Non-resonating nodes** (NRN): nodes with ``W[k,k] = 0``, whose self term ``M[k,k]`` is a
  frequency-independent reactance; their screw moves that reactance (a coupling-type offset).
- **Input/output coupling screws** (``port_coupling_screws``): screws on ``M[S,1]`` and
  ``M[N,L]``, each loading only its resonator (the port is no resonator).
- **Parasitic couplings** (``parasitic_couplings``): every manufactured unit gets small seeded
  couplings between the resonators the design leaves uncoupled.
- **Waveguide dispersion** (``guide_coupling_scale``): an inductive iris's normalised reactance is
  ``X/Z0 = (a / lam_g) tan^2(pi d / 2a)`` in the small-aperture limit (Marcuvitz, *Waveguide
  Handbook*, 1951, sec. 5-1), and the impedance inverter it forms is ``K/Z0 ~ X/Z0`` for small X
  (Matthaei, Young and Jones, 1964, sec. 8.06). Every coupling therefore scales with
  ``lam_g(f0) / lam_g(f) = sqrt(f^2 - fc^2) / sqrt(f0^2 - fc^2)``, fc the cutoff of the guide's
  dominant mode; the resonators keep the lumped frequency mapping.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from tunekit.filters.screws import ScrewModel, hash_normal

# A manufacturing stream of its own (tunekit.filters.screws uses 1-3); never renumber.
STREAM_PARASITIC = 17


def per_resonator_losses(
    q_unloaded: float | list[float], order: int, fractional_bandwidth: float, non_resonating: list[int]
) -> np.ndarray:
    """``(N,)`` loss of each node: ``1/(FBW Qu_k)``, 0 for an infinite Q and at non-resonating nodes."""
    q = np.broadcast_to(np.asarray(q_unloaded, dtype=float), (order,)).copy()
    g = np.where(np.isinf(q), 0.0, 1.0 / (fractional_bandwidth * q))
    for k in non_resonating:
        g[k - 1] = 0.0
    return g


def add_port_coupling_screws(
    model: ScrewModel,
    design: np.ndarray,
    *,
    coupling_sensitivity: float,
    loading: float,
    nonlinearity: float,
    limits: list[tuple[float, float]],
) -> ScrewModel:
    """``model`` with two more screws, ``CS-1`` on ``M[S,1]`` and ``CN-L`` on ``M[N,L]``.

    Each moves ``|M|`` by ``coupling_sensitivity`` per screw unit and its resonator's ``M[k,k]`` by
    ``loading * coupling_sensitivity``; ``limits`` are their two ``[low, high]`` ranges.
    """
    size = design.shape[0]
    order = size - 2
    names, targets, shapes = [], [], []
    for port, k, name in ((0, 1, "CS-1"), (size - 1, order, f"C{order}-L")):
        d = np.zeros((size, size))
        sign = math.copysign(1.0, design[port, k]) if design[port, k] != 0 else 1.0
        d[port, k] = d[k, port] = coupling_sensitivity * sign
        d[k, k] = loading * coupling_sensitivity
        names.append(name)
        targets.append((min(port, k), max(port, k)))
        shapes.append(d)
    derivative = np.concatenate((model.derivative, np.stack(shapes)))
    return replace(
        model,
        names=[*model.names, *names],
        targets=[*model.targets, *targets],
        derivative=derivative,
        curvature=np.concatenate((model.curvature, nonlinearity * np.stack(shapes))),
        low=np.concatenate((model.low, [lo for lo, _ in limits])),
        high=np.concatenate((model.high, [hi for _, hi in limits])),
    )


def name_non_resonating_screws(model: ScrewModel, non_resonating: list[int]) -> ScrewModel:
    """Resonator screws ``R{k}`` on non-resonating nodes renamed ``N{k}``."""
    rename = {f"R{k}": f"N{k}" for k in non_resonating}
    return replace(model, names=[rename.get(name, name) for name in model.names])


def uncoupled_pairs(design: np.ndarray) -> list[tuple[int, int]]:
    """Resonator pairs ``(i, j)``, ``1 <= i < j <= N``, the design leaves uncoupled."""
    size = design.shape[0]
    return [(i, j) for i in range(1, size - 1) for j in range(i + 1, size - 1) if design[i, j] == 0.0]


def parasitic_couplings(
    seeds: torch.Tensor, design: np.ndarray, spread: float, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """``(n, N+2, N+2)`` symmetric: ``spread * N(0, 1)`` on every pair of ``uncoupled_pairs``, per seed."""
    seeds = torch.as_tensor(seeds, dtype=torch.int64, device=device).reshape(-1)
    size = design.shape[0]
    pairs = uncoupled_pairs(design)
    out = torch.zeros(seeds.shape[0], size, size, dtype=torch.float64, device=device)
    if pairs and spread > 0:
        values = spread * hash_normal(seeds, STREAM_PARASITIC, len(pairs))
        rows = torch.tensor([i for i, _ in pairs], device=device)
        cols = torch.tensor([j for _, j in pairs], device=device)
        out[:, rows, cols] = values
        out[:, cols, rows] = values
    return out.to(dtype)


def guide_coupling_scale(frequencies_mhz: torch.Tensor, centre_mhz: float, cutoff_mhz: float) -> torch.Tensor:
    """``(P,)`` ``lam_g(f0) / lam_g(f) = sqrt(f^2 - fc^2) / sqrt(f0^2 - fc^2)``, 1 at the centre."""
    f = frequencies_mhz.to(torch.float64)
    return torch.sqrt(f * f - cutoff_mhz**2) / math.sqrt(centre_mhz**2 - cutoff_mhz**2)
