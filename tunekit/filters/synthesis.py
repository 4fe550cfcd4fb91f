"""Coupling-matrix synthesis: from an order, a return loss and transmission zeros to an N+2 matrix.

Runs once per filter model, so it is plain float64 numpy; everything per step is torch.

- ``chebyshev_chain_matrix``: the all-pole Chebyshev chain from the lowpass g-values.
- ``generalised_chebyshev_matrix``: Cameron's recursion for the polynomials F, P and E of a
  generalised Chebyshev filter with finite transmission zeros, the transversal matrix from the
  residues of y21 and y22, then similarity rotations to the folded canonical form
  (``fold``; ``fold_with_rotation`` also returns the rotation, which ``tunekit.filters.rational``
  needs to carry a loss per mode onto the resonators).

Matrices follow the book form of ``tunekit.filters.response`` (nodes S, 1..N, L), so a resonator
with self coupling ``M[k, k]`` resonates at ``lam = -M[k, k]`` and a transmission zero prescribed at
``lam = w`` appears in |S21| at ``lam = w``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.polynomial import polynomial as npoly

# 10 log10(e) * 4 = 40 / ln 10: the textbook 17.37 written exactly.
_NEPER_DB4 = 40.0 / math.log(10.0)


def ripple_db(return_loss_db: float) -> float:
    """Passband ripple ``L_Ar = -10 log10(1 - 10^(-RL/10))`` of a Chebyshev response, dB."""
    return -10.0 * math.log10(1.0 - 10.0 ** (-return_loss_db / 10.0))


def chebyshev_g_values(order: int, return_loss_db: float) -> np.ndarray:
    """Lowpass prototype elements ``g_0 .. g_{N+1}`` of an all-pole Chebyshev filter."""
    if order < 1:
        raise ValueError(f"filter order must be >= 1, got {order}")
    beta = math.log(1.0 / math.tanh(ripple_db(return_loss_db) / _NEPER_DB4))
    gamma = math.sinh(beta / (2 * order))
    a = [math.sin((2 * k - 1) * math.pi / (2 * order)) for k in range(1, order + 1)]
    b = [gamma**2 + math.sin(k * math.pi / order) ** 2 for k in range(1, order + 1)]
    g = [1.0, 2.0 * a[0] / gamma]
    for k in range(2, order + 1):
        g.append(4.0 * a[k - 2] * a[k - 1] / (b[k - 2] * g[k - 1]))
    g.append(1.0 if order % 2 else 1.0 / math.tanh(beta / 4.0) ** 2)
    return np.array(g)


def chebyshev_chain_matrix(order: int, return_loss_db: float) -> np.ndarray:
    """``(N+2, N+2)`` chain matrix of the all-pole Chebyshev filter (synchronous, no cross couplings)."""
    g = chebyshev_g_values(order, return_loss_db)
    m = np.zeros((order + 2, order + 2))
    for k in range(order + 1):
        m[k, k + 1] = m[k + 1, k] = 1.0 / math.sqrt(g[k] * g[k + 1])
    return m


def characteristic_polynomials(order: int, return_loss_db: float, zeros: Sequence[float] = ()):
    """Cameron's polynomials of a generalised Chebyshev filter, in the frequency variable ``lam``.

    Args:
        order: number of resonators N.
        return_loss_db: equiripple passband return loss, dB.
        zeros: finite transmission zeros, normalised frequency, real, outside [-1, 1]; at most N - 1.

    Returns:
        ``(F, P, E_roots, eps)``: monic real coefficient arrays (lowest power first) of F(lam)
        (reflection zeros) and P(lam) (transmission zeros), the N roots of E(lam) (upper half plane),
        and the constant with ``S11 = F/E``, ``S21 = P/(eps E)`` up to unit-modulus factors.
    """
    zeros = [float(z) for z in zeros]
    if len(zeros) > order - 1:
        raise ValueError(f"at most order - 1 = {order - 1} finite transmission zeros, got {len(zeros)}")
    for z in zeros:
        if not math.isfinite(z) or abs(z) <= 1.0:
            raise ValueError(f"transmission zero at lam = {z}: it must lie outside the passband [-1, 1]")
    # U_n (polynomial) and V_n / sqrt(lam^2 - 1) (polynomial) of cosh(sum arccosh x_n(lam)).
    u = np.array([1.0])
    v = np.array([0.0])
    for z in zeros + [math.inf] * (order - len(zeros)):
        a = 0.0 if math.isinf(z) else 1.0 / z
        b = math.sqrt(1.0 - a * a)
        shift = np.array([-a, 1.0])
        u, v = (
            npoly.polyadd(npoly.polymul(shift, u), b * npoly.polymul([-1.0, 0.0, 1.0], v)),
            npoly.polyadd(npoly.polymul(shift, v), b * u),
        )
    f = u[: order + 1] / u[order]
    p = npoly.polyfromroots(zeros) if zeros else np.array([1.0])
    eps = abs(npoly.polyval(1.0, p)) / (abs(npoly.polyval(1.0, f)) * math.sqrt(10.0 ** (return_loss_db / 10.0) - 1.0))
    # |E|^2 = |F|^2 + |P|^2/eps^2 = |F - jP/eps|^2 on the real axis; E's roots are those of
    # F - jP/eps reflected into the upper half plane (s = j lam in the left half plane).
    pad = np.zeros(order + 1, dtype=complex)
    pad[: len(p)] = p
    roots = npoly.polyroots(f - 1j * pad / eps)
    roots = np.where(roots.imag < 0, roots.conj(), roots)
    return f, p, roots, eps


def transversal_matrix(order: int, return_loss_db: float, zeros: Sequence[float] = ()) -> np.ndarray:
    """``(N+2, N+2)`` transversal matrix: every resonator coupled to S and L, no inter-resonator coupling."""
    f, p, e_roots, eps = characteristic_polynomials(order, return_loss_db, zeros)
    nfz = len(zeros)
    # s-plane polynomials (s = j lam), Cameron's conventions: F and E monic, P multiplied by j when
    # N - nfz is even so that F, P and E satisfy the unitary conditions with real residues.
    f_s = npoly.polyfromroots(1j * npoly.polyroots(f)) if order > 0 else np.array([1.0 + 0j])
    p_s = npoly.polyfromroots(1j * np.asarray(zeros, dtype=float)) if nfz else np.array([1.0 + 0j])
    if (order - nfz) % 2 == 0:
        p_s = 1j * p_s
    e_s = npoly.polyfromroots(1j * e_roots)
    c = e_s + f_s
    even = np.arange(order + 1) % 2 == 0
    m1 = np.where(even, c.real, 1j * c.imag)
    n1 = np.where(even, 1j * c.imag, c.real)
    denominator, y22_numerator = (m1, n1) if order % 2 == 0 else (n1, m1)
    y21_numerator = p_s / eps

    poles = npoly.polyroots(denominator)  # j * lambda_k
    lambdas = np.sort((poles / 1j).real)
    poles = 1j * lambdas
    derivative = npoly.polyder(denominator)
    r22 = npoly.polyval(poles, y22_numerator) / npoly.polyval(poles, derivative)
    r21 = npoly.polyval(poles, y21_numerator) / npoly.polyval(poles, derivative)
    # Residues of a lossless two-port are real up to rounding; fail loudly if the polynomials are not.
    if np.max(np.abs(r22.imag)) > 1e-6 * np.max(np.abs(r22)) or np.max(np.abs(r21.imag)) > 1e-6 * np.max(np.abs(r21)):
        raise ValueError("synthesis failed: the admittance residues are not real (ill-conditioned zeros?)")
    r22, r21 = r22.real, r21.real
    if np.any(r22 <= 0):
        raise ValueError("synthesis failed: a y22 residue is not positive (ill-conditioned zeros?)")
    m = np.zeros((order + 2, order + 2))
    m[0, 1:-1] = m[1:-1, 0] = r21 / np.sqrt(r22)
    m[-1, 1:-1] = m[1:-1, -1] = np.sqrt(r22)
    m[np.arange(1, order + 1), np.arange(1, order + 1)] = -lambdas
    return m


def rotate(matrix: np.ndarray, i: int, j: int, theta: float) -> np.ndarray:
    """Similarity rotation ``R M R^T`` in the plane ``(i, j)``: the response does not change."""
    r = _rotation(matrix.shape[0], i, j, theta)
    return r @ matrix @ r.T


def _rotation(size: int, i: int, j: int, theta: float) -> np.ndarray:
    r = np.eye(size)
    c, s = math.cos(theta), math.sin(theta)
    r[i, i] = r[j, j] = c
    r[i, j], r[j, i] = -s, s
    return r


def _angle(numerator: float, denominator: float) -> float:
    """``atan(numerator / denominator)``, defined when the denominator vanishes."""
    if denominator == 0.0:
        return 0.0 if numerator == 0.0 else math.copysign(math.pi / 2, numerator)
    return math.atan(numerator / denominator)


def fold(matrix: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Reduce an ``(N+2, N+2)`` matrix (e.g. transversal) to the folded canonical form.

    Alternately annihilates the outer row and column, working inwards (Cameron 2003): entries of
    row ``k`` from the far end towards the diagonal with rotations in columns ``(l-1, l)``, then
    entries of column ``l`` with rotations in rows ``(k, k+1)``. Main-line couplings are made
    positive and rounding residue below ``tolerance`` is set to zero.
    """
    return fold_with_rotation(matrix, tolerance)[0]


def fold_with_rotation(matrix: np.ndarray, tolerance: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """``fold`` and the orthogonal ``R`` it applied: ``folded = R matrix R^T`` (up to the rounding residue
    ``fold`` sets to zero). ``R`` only rotates the resonator nodes; its S entry is 1 and its L entry
    is -1 where making ``M_NL`` positive flipped the load's sign (which flips the sign of S21)."""
    m = np.array(matrix, dtype=float)
    size = m.shape[0]
    total = np.eye(size)
    for sweep in range(1, size - 2):
        if sweep % 2 == 1:
            row = (sweep + 1) // 2 - 1
            for j in range(1, size - 1 - sweep):
                col = size - row - j - 1
                r = _rotation(size, col - 1, col, _angle(-m[row, col], m[row, col - 1]))
                m, total = r @ m @ r.T, r @ total
        else:
            col = size - sweep // 2
            for j in range(1, size - 1 - sweep):
                row = sweep // 2 + j
                r = _rotation(size, row, row + 1, _angle(m[row, col], m[row + 1, col]))
                m, total = r @ m @ r.T, r @ total
    for k in range(size - 1):
        if m[k, k + 1] < 0:
            m[k + 1, :] *= -1.0
            m[:, k + 1] *= -1.0
            total[k + 1, :] *= -1.0
    scale = max(1.0, float(np.max(np.abs(m))))
    m[np.abs(m) < tolerance * scale] = 0.0
    return 0.5 * (m + m.T), total


def generalised_chebyshev_matrix(order: int, return_loss_db: float, zeros: Sequence[float] = ()) -> np.ndarray:
    """``(N+2, N+2)`` folded matrix of a generalised Chebyshev filter with these finite zeros (lam units)."""
    if not zeros:
        return chebyshev_chain_matrix(order, return_loss_db)
    return fold(transversal_matrix(order, return_loss_db, zeros))


def matrix_problems(matrix, order: int | None = None, tolerance: float = 1e-9) -> list[str]:
    """What is wrong with an explicit coupling matrix (empty when it is usable)."""
    try:
        m = np.asarray(matrix, dtype=float)
    except (TypeError, ValueError):
        return ["must be a square list of lists of numbers (rows S, 1..N, L)"]
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        return [f"must be square (N+2 rows of N+2 numbers, nodes S, 1..N, L), got shape {m.shape}"]
    problems = []
    if m.shape[0] < 3:
        problems.append(f"needs at least one resonator (3 x 3), got {m.shape[0]} x {m.shape[0]}")
    if order is not None and m.shape[0] != order + 2:
        problems.append(f"has {m.shape[0]} rows but order = {order} needs order + 2 = {order + 2}")
    if not np.all(np.isfinite(m)):
        problems.append("contains NaN or Inf")
    else:
        asym = np.abs(m - m.T)
        if asym.max() > tolerance * max(1.0, float(np.abs(m).max())):
            i, j = np.unravel_index(int(asym.argmax()), asym.shape)
            problems.append(f"must be symmetric, but entry [{i}][{j}] = {m[i, j]} differs from [{j}][{i}] = {m[j, i]}")
    return problems
