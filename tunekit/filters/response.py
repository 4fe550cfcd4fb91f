"""S-parameters of an (N+2) x (N+2) coupling matrix, batched over filter states.

Nodes are ordered S, 1..N, L. In the book form (`docs/physics.md`, section "Response")::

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
# The fast path's CPU blocks: states x (N+2) x points, about 1 MB per float64 temporary.
_FAST_BLOCK_ENTRIES = 1 << 17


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
    """``(n, K, K)`` real matrices, ``(P,)`` lam, ``(n,)`` loss -> three ``(n, P)`` complex tensors.

    On the CPU the batch is done in blocks whose temporaries stay in cache (fresh allocations of
    tens of MB cost page faults that outweigh the arithmetic); a GPU takes the batch at once.
    """
    n, size, _ = matrix.shape
    block = n if matrix.device.type != "cpu" else max(1, _FAST_BLOCK_ENTRIES // (size * lam.shape[0]))
    if n <= block:
        return _fast_block(matrix, lam, loss)
    complex_dtype = torch.complex128 if matrix.dtype == torch.float64 else torch.complex64
    out = torch.empty(3, n, lam.shape[0], dtype=complex_dtype, device=matrix.device)
    for start in range(0, n, block):
        stop = min(n, start + block)
        for target, part in zip(out, _fast_block(matrix[start:stop], lam, loss[start:stop])):
            target[start:stop] = part
    return out[0], out[1], out[2]


def _fast_block(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor):
    """The fast path on one block of states.

    With ``d_k = 1 / (lam + mu_k - jg)`` and ``s_k``, ``l_k`` the couplings of S and L to eigenmode
    k, the port block is ``Z = [[M_SS - j, M_SL], [M_SL, M_LL - j]] - sum_k d_k [s_k; l_k][s_k, l_k]``.
    Every entry of Z is linear in the ``d_k``; so is ``det Z`` once its quadratic part is rewritten:
    ``(sum d s^2)(sum d l^2) - (sum d s l)^2 = sum_{k<m} c_km d_k d_m`` with
    ``c_km = (s_k l_m - s_m l_k)^2`` (Cauchy-Binet: the k = m terms cancel exactly, where summed
    naively they cancel in floating point and ruin ``det Z`` next to a lossless pole), and
    ``d_k d_m = (d_k - d_m) / (mu_m - mu_k)``. Hence five real rows of per-mode weights and one
    batched product give Z and ``det Z`` at every point. The partial fractions need distinct
    eigenvalues; states with a (nearly) repeated one take the direct path.
    """
    dtype, device = matrix.dtype, matrix.device
    eps = torch.finfo(dtype).eps
    mu, vectors = torch.linalg.eigh(matrix[:, 1:-1, 1:-1])  # (n, N), (n, N, N)
    u = matrix[:, [0, -1], 1:-1] @ vectors  # (n, 2, N): couplings of S and L to each eigenmode
    s, l = u[:, 0], u[:, 1]
    a, b, c = matrix[:, 0, 0, None], matrix[:, -1, -1, None], matrix[:, 0, -1, None]

    gap = mu[:, None, :] - mu[:, :, None]  # (n, N, N): mu_m - mu_k
    scale = mu.abs().amax(dim=1, keepdim=True).clamp_min(1.0)  # (n, 1)
    order = mu.shape[1]
    off = ~torch.eye(order, dtype=torch.bool, device=device)
    # An error of eps/gap in det Z: below eps^(1/3) (6e-6 in float64) the direct solve is safer.
    repeated = ((gap.abs() < eps ** (1 / 3) * scale[:, :, None]) & off).any(dim=(1, 2))
    safe_gap = torch.where(off, gap, torch.ones((), dtype=dtype, device=device))
    if order > 1:
        safe_gap = torch.where(repeated[:, None, None], torch.ones((), dtype=dtype, device=device), safe_gap)
    cross = (s[:, :, None] * l[:, None, :] - l[:, :, None] * s[:, None, :]) ** 2  # (n, N, N), zero diagonal
    rho = (cross / safe_gap).sum(dim=2)  # (n, N): sum_{m != k} c_km / (mu_m - mu_k)
    w = 2 * c * s * l - a * l * l - b * s * s + rho
    v = s * s + l * l
    # Two constant "modes" after the N eigenmodes carry the per-state constants of each row into
    # the product: mode N is 1 in the real half, mode N+1 is 1 in the imaginary half.
    zero, one = torch.zeros_like(a), torch.ones_like(a)
    rows = torch.stack(
        (
            torch.cat((-s * s, a, -one), dim=1),  # Z_SS
            torch.cat((-s * l, c, zero), dim=1),  # Z_SL
            torch.cat((-l * l, b, -one), dim=1),  # Z_LL
            torch.cat((w, a * b - 1.0 - c * c, zero), dim=1),  # det Z = R3 + j R4
            torch.cat((v, -(a + b), zero), dim=1),
        ),
        dim=1,
    )  # (n, 5, N + 2)

    # d = x/(x^2 + g^2) + j g/(x^2 + g^2) with x = lam + mu: real and imaginary parts of every row's
    # sum over the modes come out of one real product (n, 5, N+2) @ (n, N+2, 2P).
    n, num_points = mu.shape[0], lam.shape[0]
    x = mu[:, :, None] + lam[None, None, :]  # (n, N, P)
    if not bool((loss > 0).all()):  # an exact pole of a lossless state: d = 1/x must stay finite
        x = torch.where(x == 0, torch.full((), eps * eps, dtype=dtype, device=device), x)
    g = loss[:, None, None]
    inv = torch.addcmul(g * g, x, x).reciprocal()
    if torch.is_grad_enabled() and (matrix.requires_grad or loss.requires_grad):  # out= has no autograd
        ones, zeros = torch.ones_like(x[:, :1]), torch.zeros_like(x[:, :1])
        terms = torch.cat(
            (torch.cat((x * inv, g * inv), dim=-1), torch.cat((ones, zeros), -1), torch.cat((zeros, ones), -1)), dim=1
        )
    else:
        terms = torch.empty(n, order + 2, 2 * num_points, dtype=dtype, device=device)
        torch.mul(x, inv, out=terms[:, :order, :num_points])
        torch.mul(inv, g, out=terms[:, :order, num_points:])
        terms[:, order:].zero_()
        terms[:, order, :num_points] = 1.0
        terms[:, order + 1, num_points:] = 1.0
    sums = rows @ terms  # (n, 5, 2P)
    re, im = sums[:, :, :num_points], sums[:, :, num_points:]
    dr = re[:, 3] - im[:, 4]
    di = re[:, 4] + im[:, 3]
    # 2j z / det = j z conj(det) k with k = 2 / |det|^2
    k = 2.0 / torch.addcmul(dr * dr, di, di)
    kr, ki = dr * k, di * k

    def two_j_over_det(row: int, plus_one: bool) -> torch.Tensor:
        zr, zi = re[:, row], im[:, row]
        real = torch.addcmul(zr * ki, zi, kr, value=-1.0)
        if plus_one:
            real.add_(1.0)
        return torch.complex(real, torch.addcmul(zr * kr, zi, ki))

    s11, s21, s22 = two_j_over_det(2, True), two_j_over_det(1, False), two_j_over_det(0, True)
    if order > 1 and bool(repeated.any()):
        idx = repeated.nonzero().flatten()
        d11, d21, d22 = _direct(matrix[idx], lam, loss[idx])
        s11, s21, s22 = (t.index_put((idx,), d) for t, d in ((s11, d11), (s21, d21), (s22, d22)))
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
