"""S-parameters of an (N+2) x (N+2) coupling matrix, batched over filter states.

Nodes are ordered S, 1..N, L. In the book form (DOMAIN.md section 2)::

    A(lam) = lam*W - j*R + M - j*G
    S11 = 1 + 2j [A^-1]_SS     S21 = -2j [A^-1]_LS     S22 = 1 + 2j [A^-1]_LL

with ``W`` the identity less its S and L entries, ``R = diag(1, 0, ..., 0, 1)`` and
``G = g * W`` the resonator loss, ``g = 1 / (FBW * Qu)``.

Two paths give the same numbers:

- ``direct``: one complex (N+2) x (N+2) solve per state and frequency point (the reference).
- ``fast``: the inner N x N block ``M_in`` is real symmetric and a uniform loss only shifts
  ``lam``, so one real eigendecomposition ``M_in = V diag(mu) V^T`` per state turns the inner
  inverse into ``V diag(1 / (lam + mu - j g)) V^T``. Folding it onto the ports (the Schur complement
  on S and L) leaves, per frequency point, three real rational sums over the N eigenvalues (done as
  one batched real matrix product) and a closed-form 2 x 2 complex solve. Source-load coupling and S/L
  self terms sit in that 2 x 2 block.

``response(..., method="auto")`` takes the fast path whenever it applies (uniform loss) and the
direct one otherwise (a loss that differs between resonators makes ``M_in - jG`` non-Hermitian).

Shapes: ``(..., N+2, N+2)`` matrices (any leading batch dimensions), ``(P,)`` normalised
frequencies; every output is ``(..., P)`` complex.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import torch

Method = Literal["auto", "fast", "direct"]

# The direct path solves chunks of (states x points) systems no bigger than this many complex
# entries, so a 4096-state, order-8 sweep does not allocate gigabytes at once.
_DIRECT_CHUNK_ENTRIES = 1 << 22


class SParameters(NamedTuple):
    """Complex ``(..., P)`` reflection and transmission of each state."""

    s11: torch.Tensor
    s21: torch.Tensor
    s22: torch.Tensor


def normalised_frequency(frequencies_mhz: torch.Tensor, f1_mhz: float, f2_mhz: float) -> torch.Tensor:
    """Lowpass-to-bandpass mapping ``lam = (f0/BW) (f/f0 - f0/f)``, ``f0 = sqrt(f1 f2)``, ``BW = f2 - f1``.

    The band edges map to ``lam = -1`` and ``+1``.
    """
    f0 = math.sqrt(f1_mhz * f2_mhz)
    bw = f2_mhz - f1_mhz
    return (f0 / bw) * (frequencies_mhz / f0 - f0 / frequencies_mhz)


def resonator_loss(q_unloaded: float, fractional_bandwidth: float) -> float:
    """Normalised resonator loss ``g = 1 / (FBW * Qu)``; 0 for an infinite (lossless) Q."""
    if math.isinf(q_unloaded):
        return 0.0
    return 1.0 / (fractional_bandwidth * q_unloaded)


def response(
    matrix: torch.Tensor,
    lam: torch.Tensor,
    loss: float | torch.Tensor = 0.0,
    *,
    method: Method = "auto",
) -> SParameters:
    """S11, S21 and S22 of coupling matrices over normalised frequencies.

    Args:
        matrix: ``(..., N+2, N+2)`` real symmetric coupling matrices, float32 or float64.
        lam: ``(P,)`` normalised frequencies (see ``normalised_frequency``).
        loss: resonator loss ``g = 1/(FBW Qu)``: a float, a ``(...)`` tensor (one per state), or a
            ``(..., N)`` tensor (one per resonator, which needs the direct path).
        method: ``fast`` (eigendecomposition), ``direct`` (per-point solve) or ``auto``.

    Returns:
        ``SParameters`` of complex ``(..., P)`` tensors.
    """
    if matrix.ndim < 2 or matrix.shape[-1] != matrix.shape[-2] or matrix.shape[-1] < 3:
        raise ValueError(f"coupling matrix must be (..., N+2, N+2) with N >= 1, got {tuple(matrix.shape)}")
    if matrix.is_complex():
        raise ValueError("coupling matrix must be real; put resonator loss in `loss`")
    size = matrix.shape[-1]
    batch_shape = matrix.shape[:-2]
    lam = torch.as_tensor(lam, dtype=matrix.dtype, device=matrix.device).reshape(-1)
    loss = torch.as_tensor(loss, dtype=matrix.dtype, device=matrix.device)
    per_resonator = loss.ndim == len(batch_shape) + 1 and loss.shape[-1] == size - 2
    if not per_resonator:
        loss = loss.expand(batch_shape)
    if method == "auto":
        method = "direct" if per_resonator else "fast"
    if method == "fast" and per_resonator:
        raise ValueError("the fast path needs the same loss on every resonator; use method='direct'")

    flat = matrix.reshape(-1, size, size)
    if per_resonator:
        flat_loss = loss.expand(*batch_shape, size - 2).reshape(-1, size - 2)
    else:
        flat_loss = loss.reshape(-1)
    if method == "fast":
        s11, s21, s22 = _fast(flat, lam, flat_loss)
    elif method == "direct":
        s11, s21, s22 = _direct(flat, lam, flat_loss)
    else:
        raise ValueError(f"unknown response method {method!r}; use 'auto', 'fast' or 'direct'")
    out_shape = (*batch_shape, lam.shape[0])
    return SParameters(s11.reshape(out_shape), s21.reshape(out_shape), s22.reshape(out_shape))


def _fast(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor):
    """``(n, K, K)`` real matrices, ``(P,)`` lam, ``(n,)`` loss -> three ``(n, P)`` complex tensors."""
    inner = matrix[:, 1:-1, 1:-1]
    mu, vectors = torch.linalg.eigh(inner)  # (n, N), (n, N, N)
    ports_to_inner = matrix[:, [0, -1], 1:-1]  # (n, 2, N): couplings of S and L to the resonators
    u = ports_to_inner @ vectors  # (n, 2, N): port couplings to each eigenmode
    u_s, u_l = u[:, 0], u[:, 1]
    weights = torch.stack((u_s * u_s, u_s * u_l, u_l * u_l), dim=-1)  # (n, N, 3)

    # 1 / (x - jg) = (x + jg) / (x^2 + g^2) with x = lam + mu: both parts are real sums over the
    # modes, so one real batched product (n, 2P, N) @ (n, N, 3) gives every port term at once.
    x = lam[None, :, None] + mu[:, None, :]  # (n, P, N)
    g = loss[:, None, None]
    tiny = torch.finfo(matrix.dtype).eps ** 2  # keeps an exact lossless resonance finite
    inv = torch.reciprocal((x * x + g * g).clamp_min(tiny))
    num_points = lam.shape[0]
    sums = torch.cat((x * inv, inv), dim=1) @ weights  # (n, 2P, 3)
    c_re = sums[:, :num_points]
    c_im = sums[:, num_points:] * loss[:, None, None]

    # Z = M_ports - j I - C, symmetric 2 x 2 per point; its inverse is the port block of A^-1.
    m_ss = matrix[:, 0, 0, None]
    m_sl = matrix[:, 0, -1, None]
    m_ll = matrix[:, -1, -1, None]
    z_ss = torch.complex(m_ss - c_re[..., 0], -1.0 - c_im[..., 0])
    z_sl = torch.complex(m_sl - c_re[..., 1], -c_im[..., 1])
    z_ll = torch.complex(m_ll - c_re[..., 2], -1.0 - c_im[..., 2])
    two_j_over_det = 2j / (z_ss * z_ll - z_sl * z_sl)
    s11 = 1.0 + z_ll * two_j_over_det
    s21 = z_sl * two_j_over_det
    s22 = 1.0 + z_ss * two_j_over_det
    return s11, s21, s22


def _direct(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor):
    """Reference: solve ``A(lam) X = [e_S, e_L]`` at every point. ``loss`` is ``(n,)`` or ``(n, N)``."""
    n, size, _ = matrix.shape
    complex_dtype = torch.complex128 if matrix.dtype == torch.float64 else torch.complex64
    device = matrix.device
    w = torch.ones(size, dtype=matrix.dtype, device=device)
    w[0] = w[-1] = 0.0
    r = torch.zeros(size, dtype=matrix.dtype, device=device)
    r[0] = r[-1] = 1.0
    if loss.ndim == 1:
        g = loss[:, None] * w  # (n, K)
    else:
        g = torch.zeros(n, size, dtype=matrix.dtype, device=device)
        g[:, 1:-1] = loss
    rhs = torch.zeros(size, 2, dtype=complex_dtype, device=device)
    rhs[0, 0] = rhs[-1, 1] = 1.0

    per_state = lam.shape[0] * size * size
    chunk = max(1, _DIRECT_CHUNK_ENTRIES // per_state)
    outputs = []
    for start in range(0, n, chunk):
        m = matrix[start : start + chunk]
        diagonal_imag = -(r + g[start : start + chunk])  # (c, K)
        a = m[:, None].to(complex_dtype) + torch.diag_embed(
            torch.complex(lam[None, :, None] * w, diagonal_imag[:, None, :].expand(-1, lam.shape[0], -1))
        )  # (c, P, K, K)
        x = torch.linalg.solve(a, rhs.expand(*a.shape[:-2], size, 2))
        outputs.append((1.0 + 2j * x[..., 0, 0], -2j * x[..., -1, 0], 1.0 + 2j * x[..., -1, 1]))
    return tuple(torch.cat(parts, dim=0) for parts in zip(*outputs))
