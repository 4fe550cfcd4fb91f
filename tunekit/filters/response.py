"""S-parameters of an (N+2) x (N+2) coupling matrix, batched over filter states.

Nodes are ordered S, 1..N, L. In the book form (`docs/physics.md`, section "Response")::

    A(lam) = lam*W - j*R + M - j*G
    S11 = 1 + 2j [A^-1]_SS     S21 = -2j [A^-1]_LS     S22 = 1 + 2j [A^-1]_LL

with ``W`` the identity less its S and L entries, ``R = diag(1, 0, ..., 0, 1)`` and
``G = g * W`` the resonator loss, ``g = 1 / (FBW * Qu)``.

Three paths give the same numbers:

- ``direct``: one complex (N+2) x (N+2) solve per state and frequency point (the reference). It also
  takes non-resonating nodes (``W[k,k] = 0``) and couplings that vary with frequency (a per-point
  factor on every off-diagonal entry, e.g. waveguide dispersion).
- ``fast``: the inner N x N block ``M_in`` is real symmetric and a uniform loss only shifts
  ``lam``, so one real eigendecomposition ``M_in = V diag(mu) V^T`` per state turns the inner
  inverse into ``V diag(1 / (lam + mu - j g)) V^T``. Folding it onto the ports (the Schur complement
  on S and L) leaves, per frequency point, three real rational sums over the N eigenvalues (done as
  one batched real matrix product) and a closed-form 2 x 2 complex solve. Source-load coupling and S/L
  self terms sit in that 2 x 2 block.

- ``eig``: a loss that differs between resonators makes ``M_in - jG`` complex symmetric, not
  Hermitian; one complex eigendecomposition ``M_in - jG = V diag(mu) V^-1`` per state still folds
  the inner block onto the ports (``Z = A_pp - sum_k (A_p,in V)_k (V^-1 A_in,p)_k / (lam + mu_k)``)
  and leaves a 2 x 2 solve per point. Done in complex128 whatever the input dtype; states whose
  eigenvectors are ill-conditioned take the direct path.

``response(..., method="auto")`` takes the fast path for a uniform loss, ``eig`` for a loss per
resonator, and the direct one with non-resonating nodes or frequency-dependent couplings.

Shapes: ``(..., N+2, N+2)`` matrices (any leading batch dimensions), ``(P,)`` normalised
frequencies; every output is ``(..., P)`` complex.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from typing import Literal, NamedTuple

import numpy as np
import torch

Method = Literal["auto", "fast", "direct"]

# The direct path solves chunks of (states x points) systems no bigger than this many complex
# entries, so a 4096-state, order-8 sweep does not allocate gigabytes at once.
_DIRECT_CHUNK_ENTRIES = 1 << 22
# The fast path's CPU blocks: states x (N+2) x points, about 1 MB per float64 temporary.
_FAST_BLOCK_ENTRIES = 1 << 17
# Up to this many states, inside ``small_batches()``, the CPU fast path runs in numpy
# (``_fast_block_numpy``): for a few states the ~60 torch operations of ``_fast_block`` cost their
# dispatch overhead (microseconds each), not arithmetic, and a single-env step (gymnasium, SB3) is
# made of them. The two agree to float tolerance, not bit for bit, so the choice is made per env
# (the gymnasium envs of ``tunekit.env.gym`` with at most this many units), not per call: a data set
# sampled in chunks gets the same bits whatever the size of its last chunk, a seeded run its pinned ones.
SMALL_BATCH_STATES = 32
_small_batches: contextvars.ContextVar[bool] = contextvars.ContextVar("tunekit_small_batches", default=False)


def small_batch_numpy(num_states: int, device: torch.device) -> bool:
    """True where a computation over ``num_states`` states on ``device`` takes its numpy twin: inside
    ``small_batches()``, on the CPU, at most ``SMALL_BATCH_STATES`` states (read at call time, so a
    benchmark may set it to 0). The physics' twin agrees to float tolerance; the twins elsewhere
    (``tunekit.rewards.direction``, ``tunekit.env.tuning_env``) are bit for bit."""
    return _small_batches.get() and num_states <= SMALL_BATCH_STATES and device.type == "cpu"


@contextlib.contextmanager
def small_batches(enabled: bool = True):
    """Within the block, CPU fast-path responses of at most ``SMALL_BATCH_STATES`` states take numpy."""
    token = _small_batches.set(enabled)
    try:
        yield
    finally:
        _small_batches.reset(token)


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
    non_resonating: torch.Tensor | None = None,
    coupling_scale: torch.Tensor | None = None,
) -> SParameters:
    """S11, S21 and S22 of coupling matrices over normalised frequencies.

    Args:
        matrix: ``(..., N+2, N+2)`` real symmetric coupling matrices, float32 or float64.
        lam: ``(P,)`` normalised frequencies (see ``normalised_frequency``).
        loss: resonator loss ``g = 1/(FBW Qu)``: a float, a ``(...)`` tensor (one per state), or a
            ``(..., N)`` tensor (one per resonator: the ``eig`` or ``direct`` path).
        method: ``fast`` (eigendecomposition), ``eig`` (complex eigendecomposition, per-resonator
            loss), ``direct`` (per-point solve) or ``auto``.
        non_resonating: ``(N,)`` bool, the resonator nodes without a frequency term (``W[k,k] = 0``);
            give them no loss. Needs the direct path.
        coupling_scale: ``(P,)`` factor on every off-diagonal entry at each point (frequency-dependent
            couplings; 1 at every point is the plain matrix). Needs the direct path.

    Returns:
        ``SParameters`` of complex ``(..., P)`` tensors.
    """
    if (
        non_resonating is None and coupling_scale is None and method in ("auto", "fast") and matrix.ndim == 3
        and _small_batches.get() and matrix.shape[0] <= SMALL_BATCH_STATES and matrix.device.type == "cpu"
        and isinstance(loss, float) and isinstance(lam, torch.Tensor) and lam.dtype == matrix.dtype
        and lam.ndim == 1 and lam.device.type == "cpu" and matrix.shape[-1] == matrix.shape[-2] >= 3
        and matrix.dtype in (torch.float32, torch.float64) and not (matrix.requires_grad and torch.is_grad_enabled())
    ):  # a few states of a plain model in a single-env step: straight to the numpy twin, as below would go
        return SParameters(*_fast_block_numpy(matrix, lam, loss))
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
    plain = non_resonating is None or not bool(torch.as_tensor(non_resonating).any())
    plain = plain and coupling_scale is None
    if method == "auto":
        method = ("eig" if per_resonator else "fast") if plain else "direct"
    if method == "fast" and per_resonator:
        raise ValueError("the fast path needs the same loss on every resonator; use method='eig' or 'direct'")
    if method in ("fast", "eig") and not plain:
        raise ValueError("non-resonating nodes and frequency-dependent couplings need method='direct'")

    flat = matrix.reshape(-1, size, size)
    if per_resonator:
        flat_loss = loss.expand(*batch_shape, size - 2).reshape(-1, size - 2)
    else:
        flat_loss = loss.reshape(-1)
    if method == "fast":
        s11, s21, s22 = _fast(flat, lam, flat_loss)
    elif method == "eig":
        if not per_resonator:
            flat_loss = flat_loss[:, None].expand(-1, size - 2)
        s11, s21, s22 = _eig(flat, lam, flat_loss)
    elif method == "direct":
        if non_resonating is not None:
            non_resonating = torch.as_tensor(non_resonating, dtype=torch.bool, device=matrix.device).reshape(size - 2)
        if coupling_scale is not None:
            coupling_scale = torch.as_tensor(coupling_scale, dtype=matrix.dtype, device=matrix.device).reshape(lam.shape)
        s11, s21, s22 = _direct(flat, lam, flat_loss, non_resonating, coupling_scale)
    else:
        raise ValueError(f"unknown response method {method!r}; use 'auto', 'fast', 'eig' or 'direct'")
    out_shape = (*batch_shape, lam.shape[0])
    return SParameters(s11.reshape(out_shape), s21.reshape(out_shape), s22.reshape(out_shape))


def _fast(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor):
    """``(n, K, K)`` real matrices, ``(P,)`` lam, ``(n,)`` loss -> three ``(n, P)`` complex tensors.

    On the CPU the batch is done in blocks whose temporaries stay in cache (fresh allocations of
    tens of MB cost page faults that outweigh the arithmetic); a GPU takes the batch at once.
    """
    n, size, _ = matrix.shape
    needs_grad = torch.is_grad_enabled() and (matrix.requires_grad or loss.requires_grad)
    if _small_batches.get() and matrix.device.type == "cpu" and n <= SMALL_BATCH_STATES and not needs_grad:
        return _fast_block_numpy(matrix, lam, loss)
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
        if dtype == torch.float32:
            # eps^(1/3) is 5e-3 in float32 but 6e-6 in float64: nearly every such state takes the fast
            # path there (the few left the direct solve), far cheaper than a direct solve per point
            # (cavity-12 at random screws: 11 of 256 states, which cost more than the other 245)
            d11, d21, d22 = (d.to(s11.dtype) for d in _fast_block(matrix[idx].double(), lam.double(), loss[idx].double()))
        else:
            d11, d21, d22 = _direct(matrix[idx], lam, loss[idx])
        s11, s21, s22 = (t.index_put((idx,), d) for t, d in ((s11, d11), (s21, d21), (s22, d22)))
    return s11, s21, s22


def _fast_block_numpy(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor | float):
    """``_fast_block`` in numpy, in the input's dtype, for a few CPU states without autograd.

    The same formulas step for step (see ``_fast_block``; ``tests/filters/test_response.py`` holds
    the two to float tolerance); the eigenvector signs numpy picks do not matter, every term is even
    in each mode's ``s_k``, ``l_k``. ``loss`` may be a float (every state's, as ``response`` takes it).
    """
    m = matrix.detach().numpy()
    lam_np = lam.detach().numpy()
    dtype = m.dtype
    n, size = m.shape[0], m.shape[1]
    order = size - 2
    eps, threshold, tiny, off = _numpy_constants(dtype, order)
    if isinstance(loss, float):
        g_np = np.full(n, loss, dtype=dtype)  # torch.as_tensor(loss, dtype) rounds alike
        lossless = not loss > 0
    else:
        g_np = loss.detach().numpy()
        lossless = not bool((g_np > 0).all())
    mu, vectors = np.linalg.eigh(m[:, 1:-1, 1:-1])  # (n, N), (n, N, N)
    u = m[:, [0, -1], 1:-1] @ vectors  # (n, 2, N)
    s, l = u[:, 0], u[:, 1]
    a, b, c = m[:, 0, 0, None], m[:, -1, -1, None], m[:, 0, -1, None]
    num_points = lam_np.shape[0]
    gap = mu[:, None, :] - mu[:, :, None]
    scale = np.maximum(np.abs(mu).max(axis=1, keepdims=True), 1.0)
    repeated = ((np.abs(gap) < threshold * scale[:, :, None]) & off).any(axis=(1, 2))
    safe_gap = np.where(off, gap, dtype.type(1.0))
    any_repeated = order > 1 and bool(repeated.any())
    if any_repeated:
        safe_gap = np.where(repeated[:, None, None], dtype.type(1.0), safe_gap)
    cross = (s[:, :, None] * l[:, None, :] - l[:, :, None] * s[:, None, :]) ** 2
    rho = (cross / safe_gap).sum(axis=2)
    rows = np.zeros((n, 5, order + 2), dtype=dtype)
    rows[:, 0, :order], rows[:, 0, order], rows[:, 0, order + 1] = -s * s, a[:, 0], -1.0  # Z_SS
    rows[:, 1, :order], rows[:, 1, order] = -s * l, c[:, 0]  # Z_SL
    rows[:, 2, :order], rows[:, 2, order], rows[:, 2, order + 1] = -l * l, b[:, 0], -1.0  # Z_LL
    rows[:, 3, :order] = 2 * c * s * l - a * l * l - b * s * s + rho  # det Z = R3 + j R4
    rows[:, 3, order] = (a * b - 1.0 - c * c)[:, 0]
    rows[:, 4, :order], rows[:, 4, order] = s * s + l * l, -(a + b)[:, 0]
    x = mu[:, :, None] + lam_np[None, None, :]
    if lossless:
        x = np.where(x == 0, tiny, x)
    g = g_np[:, None, None]
    inv = 1.0 / (g * g + x * x)
    terms = np.zeros((n, order + 2, 2 * num_points), dtype=dtype)
    np.multiply(x, inv, out=terms[:, :order, :num_points])
    np.multiply(inv, g, out=terms[:, :order, num_points:])
    terms[:, order, :num_points] = 1.0
    terms[:, order + 1, num_points:] = 1.0
    sums = rows @ terms  # (n, 5, 2P)
    re, im = sums[:, :, :num_points], sums[:, :, num_points:]
    dr = re[:, 3] - im[:, 4]
    di = re[:, 4] + im[:, 3]
    k = 2.0 / (dr * dr + di * di)
    kr, ki = dr * k, di * k
    # S11, S21, S22 from Z_LL, Z_SL, Z_SS (rows 2, 1, 0) at once, written as (re, im) pairs of one
    # (3, n, P) complex array: real = zr ki - zi kr (+ 1 for the reflections), imag = zr kr + zi ki
    zr, zi = re[:, 2::-1].swapaxes(0, 1), im[:, 2::-1].swapaxes(0, 1)  # (3, n, P)
    pairs = np.empty((3, n, num_points, 2), dtype=dtype)
    real = np.subtract(zr * ki, zi * kr, out=pairs[..., 0])
    real += _PLUS_ONE[dtype]
    np.add(zr * kr, zi * ki, out=pairs[..., 1])
    s11, s21, s22 = torch.from_numpy(pairs.view(np.complex128 if dtype == np.float64 else np.complex64)[..., 0]).unbind(0)
    if any_repeated:
        idx = torch.from_numpy(np.flatnonzero(repeated))
        loss_t = torch.full((n,), loss, dtype=matrix.dtype) if isinstance(loss, float) else loss
        d11, d21, d22 = _direct(matrix[idx], lam, loss_t[idx])
        s11, s21, s22 = (t.index_put((idx,), d) for t, d in ((s11, d11), (s21, d21), (s22, d22)))
    return s11, s21, s22


_PLUS_ONE = {np.dtype(t): np.array([1.0, 0.0, 1.0], dtype=t)[:, None, None] for t in (np.float32, np.float64)}
_NUMPY_CONSTANTS: dict = {}


def _numpy_constants(dtype: np.dtype, order: int):
    """``eps``, the repeated-eigenvalue threshold ``eps^(1/3)``, ``eps^2`` and the ``(N, N)`` off-diagonal mask."""
    key = (dtype, order)
    entry = _NUMPY_CONSTANTS.get(key)
    if entry is None:
        eps = float(np.finfo(dtype).eps)
        off = ~np.eye(order, dtype=bool)
        off.flags.writeable = False
        entry = _NUMPY_CONSTANTS[key] = (eps, dtype.type(eps ** (1 / 3)), dtype.type(eps * eps), off)
    return entry


def _eig(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor):
    """Per-resonator loss: ``(n, K, K)`` real, ``(P,)`` lam, ``(n, N)`` loss -> three ``(n, P)`` complex."""
    complex_dtype = torch.complex128 if matrix.dtype == torch.float64 else torch.complex64
    m = matrix.to(torch.float64)
    inner = torch.complex(m[:, 1:-1, 1:-1], -torch.diag_embed(loss.to(torch.float64)))
    mu, vectors = torch.linalg.eig(inner)  # (n, N), (n, N, N): inner = V diag(mu) V^-1
    inverse = torch.linalg.inv(vectors)
    ports = m[:, [0, -1], 1:-1].to(torch.complex128)  # (n, 2, N)
    left, right = ports @ vectors, inverse @ ports.transpose(1, 2)  # (n, 2, N), (n, N, 2)
    d = 1.0 / (lam.to(torch.float64)[None, None, :] + mu[:, :, None])  # (n, N, P)
    z = torch.einsum("nik,nkj,nkp->nijp", left, right, d)  # (n, 2, 2, P)
    base = m[:, [0, -1]][:, :, [0, -1]].to(torch.complex128) - 1j * torch.eye(2, dtype=torch.complex128, device=m.device)
    z = base[..., None] - z
    det = z[:, 0, 0] * z[:, 1, 1] - z[:, 0, 1] * z[:, 1, 0]
    s11 = 1.0 + 2j * z[:, 1, 1] / det
    s21 = 2j * z[:, 1, 0] / det
    s22 = 1.0 + 2j * z[:, 0, 0] / det
    # An ill-conditioned eigenbasis (nearly defective M_in - jG) loses digits: solve those directly.
    condition = torch.linalg.matrix_norm(vectors) * torch.linalg.matrix_norm(inverse)
    shaky = ~(condition < 1e6) | ~torch.isfinite(torch.view_as_real(s11 + s21 + s22)).all(dim=(1, 2))
    if bool(shaky.any()):
        idx = shaky.nonzero().flatten()
        parts = _direct(m[idx], lam.to(torch.float64), loss[idx].to(torch.float64))
        s11, s21, s22 = (t.index_put((idx,), p) for t, p in zip((s11, s21, s22), parts))
    return tuple(t.to(complex_dtype) for t in (s11, s21, s22))


def _direct(
    matrix: torch.Tensor,
    lam: torch.Tensor,
    loss: torch.Tensor,
    non_resonating: torch.Tensor | None = None,
    coupling_scale: torch.Tensor | None = None,
):
    """Reference: solve ``A(lam) X = [e_S, e_L]`` at every point. ``loss`` is ``(n,)`` or ``(n, N)``;
    ``non_resonating`` ``(N,)`` bool zeroes those nodes' ``W``; ``coupling_scale`` ``(P,)`` multiplies
    every off-diagonal entry at each point."""
    n, size, _ = matrix.shape
    complex_dtype = torch.complex128 if matrix.dtype == torch.float64 else torch.complex64
    device = matrix.device
    w = torch.ones(size, dtype=matrix.dtype, device=device)
    w[0] = w[-1] = 0.0
    if non_resonating is not None:
        w[1:-1] = (~non_resonating).to(matrix.dtype)
    r = torch.zeros(size, dtype=matrix.dtype, device=device)
    r[0] = r[-1] = 1.0
    if loss.ndim == 1:
        g = loss[:, None] * w  # (n, K): a non-resonating node has no resonator loss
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
        if coupling_scale is None:
            m = m[:, None]
        else:  # (c, P, K, K): off-diagonal entries scaled per point, the diagonal kept
            eye = torch.eye(size, dtype=matrix.dtype, device=device)
            factor = eye + (1 - eye) * coupling_scale[:, None, None]
            m = m[:, None] * factor[None]
        a = m.to(complex_dtype) + torch.diag_embed(
            torch.complex(lam[None, :, None] * w, diagonal_imag[:, None, :].expand(-1, lam.shape[0], -1))
        )  # (c, P, K, K)
        x = torch.linalg.solve(a, rhs.expand(*a.shape[:-2], size, 2))
        outputs.append((1.0 + 2j * x[..., 0, 0], -2j * x[..., -1, 0], 1.0 + 2j * x[..., -1, 1]))
    return tuple(torch.cat(parts, dim=0) for parts in zip(*outputs))
