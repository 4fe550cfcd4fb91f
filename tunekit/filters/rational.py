"""A coupling matrix from a sweep alone: rational fit, transversal matrix, folded form, the topology.

``extract`` (``tunekit.filters.extraction``) refines a start by Levenberg-Marquardt; from the design it
falls into wrong basins on strongly detuned units. ``rational_start`` builds a start that needs no
design, the Cauchy / vector-fitting route (Cameron, Kudsia & Mansour ch. 7-9 and 19; Macchiarella &
Traina 2006; Meng & Wu 2009), batched over sweeps (torch float64; only the folding loops over sweeps).

Conventions are the code's (``tunekit.filters.response``): nodes S, 1..N, L, ``A(lam) = lam W - jR + M - jG``,
``S11 = 1 + 2j [A^-1]_SS``, ``S21 = -2j [A^-1]_LS``, ``S22 = 1 + 2j [A^-1]_LL``, ``lam = (f0/BW)(f/f0 - f0/f)``, the
port phase loading of ``extract`` (``S11_meas = S11 exp(-j(a1 + b1 x))``, ``S21_meas = S21 exp(-j((a1 + a2) +
(b1 + b2) x)/2)``, ``x = (f - f0)/BW``) and the low-pass variable ``s = j lam``. With ``S~ = [[S11, -S21], [-S21,
S22]]`` the two-port is ``S~ = (y - I)(y + I)^-1``, ``y = 2 (I - S~)^-1 - I``, and for a matrix whose resonator
block is ``M_in - jG = V diag(mu_k - j g_k) V^T``::

    y(s) = j M_pp + sum_k c_k c_k^T / (s - p_k),    p_k = -g_k - j mu_k,    c_k = (M_p,in V)_k

(``y = j Z``, ``Z`` the Schur complement of ``A``'s resonator block, terminations left out). So a pole's
imaginary part is an eigen-frequency (``lam W + M`` resonates at ``lam = -M_kk``), its real part the mode's
loss ``g = 1/(FBW Qu)``, and the **transversal matrix** is ``M_kk = mu_k = -Im p_k``, ``M_Sk = c_Sk``,
``M_kL = c_Lk``, ``M_SL = Im y21(inf)``: real for a uniform loss, with ``M_Sk >= 0``.

Steps:

1. **Port phase from the skirts** (``port_phase``). Far from the passband ``-S11 -> exp(j c / lam)``
   (``y11 ~ r / s``, ``c = 2 sum_k c_Sk^2``). ``arg(-S_meas)``, unwrapped along the sweep, is fitted by
   least squares to ``-(a + b x) + c / lam`` on the points with ``|lam| > 2`` (the outer fifth of a
   narrower sweep) and ``|S| > 0.9`` (at least each skirt's 4 most reflecting points). Between the
   skirts the phase is known only modulo 2 pi: each reflection zero turns it by about pi, either way,
   so the number of turns is unknown, 0 to N, and each number gives its own ``(a, b)``. A delay left in
   the data is a lag that a rational fit of order N absorbs, a delay removed too much an advance that
   it cannot: the rational fit of the de-embedded reflection (``vector_fit``, one curve) is good for
   every number of turns up to the true one and fails beyond it. The last good number and the one
   before it are kept, for each port (S22; where it was not measured, the lossless
   ``-conj(S11) S21 / conj(S21)``, which carries port 2's loading): 2 x 2 starting phases.
2. **Admittance poles** (``admittance_poles``): relaxed vector fitting (Gustavsen & Semlyen 1999,
   Gustavsen 2006) of ``y`` with N common poles, on the multiplied-out form ``(I - S~)(sigma y) =
   sigma (I + S~)``, so that the error weighed is that of the sweep, not that of ``y`` (large and
   ill-determined in the passband, where ``I - S~`` is nearly singular). Complex poles without
   conjugate pairs (the low-pass prototype of a bandpass filter is not real in ``s``), started spread
   over the band with small damping, relocated as the zeros of ``sigma``, unstable ones reflected. The
   model has a term ``s H`` that takes up a port delay the skirts got wrong. (Fitting the
   S-parameters themselves gives better-conditioned poles, but their admittance is poor: an error at
   the noise level moves its poles by tenths of a bandwidth for N = 12.)
3. **Transversal matrix and port phase** (``residues_from_poles``): real residues ``R_k`` by linear least
   squares on ``(I - S~) y = I + S~``, each replaced by its closest ``c_k c_k^T``, one loss (the mean of
   the poles' real parts). Nuisance terms ``j M_SS``, ``j M_LL``, ``s H`` read the port phase the
   de-embedding left (``da = 2 atan M_ii``, ``db = 4 h_i``); it is divided out and steps 2-3 are redone
   (twice: the skirts' delays are off by a few hundredths of a radian, which the start does not
   survive). Then the **polish** (``TransversalModel``, ``polish``): Levenberg-Marquardt on the measured
   sweep over ``mu_k, M_Sk, M_kL, g, M_SL, a1, b1, a2, b2``, closed-form Jacobian ``dX = -X dZ X`` of the
   2 x 2 port block: the best N-resonator fit with one loss, the constrained rational fit. Of the
   starts the best fit is kept, unless one nearly as good (1.5 x) has weaker port couplings: a port
   delay short by a turn is mimicked by out-of-band modes coupled to that port several times more
   strongly than a filter's resonators (a phase shifter, not the filter). A fit that stays above twice
   what a free rational fit of the same order reaches is tried again from nearby delays.
4. **Folded form and topology**. ``tunekit.filters.synthesis.fold_with_rotation`` (Cameron ch. 8: the
   transversal's outer rows and columns annihilated alternately, inwards) leaves every self coupling,
   the main line, the cross couplings ``(i, N+1-i)`` and the diagonal ones ``(i, N+2-i)`` (``M_SL``, ``M_1L``,
   ``M_2N``, ...). The folded form is unique up to the signs of its rows, so a unit whose couplings lie
   inside that pattern (a chain, a folded filter with some cross couplings) comes back as it is. A
   flipped load sign (``R_LL = -1``) flips S21, which ``a2 += 2 pi`` undoes. On the recipe's ``Topology``
   the entries it holds are kept and the rest dropped (``dropped``: their rms). A topology with entries
   outside the folded pattern (a trisection) is reached by a least-squares search over rotations of
   the resonator nodes (``rotate_to_topology``); ``dropped`` says how far that got.

``extract(..., start=rs.matrix, start_phase=rs.phase, start_loss=rs.loss)`` refines the start. Limits:
the model has N resonators with frequency-independent couplings and one loss, so what such a matrix
cannot follow (waveguide dispersion, port leakage beyond ``M_SL``, a loss that differs between
resonators) stays in the residual, and where it is large the fit may prefer modes outside the band that
stand in for it; the turns between the skirts need both stop bands in the sweep (``|lam| >~ 1.5``); each
start costs a few admittance fits of ``4P x 4N`` systems (``max_points`` caps ``P``); without S22 the
matrix of a high-order filter is less well determined (S11 and S21 alone). References: R. J. Cameron,
C. M. Kudsia, R. R. Mansour, *Microwave Filters for Communication Systems*, 2nd ed., Wiley 2018, ch. 7-9,
19; G. Macchiarella, D. Traina, IEEE MWCL 16(5), 2006; M. Meng, K.-L. Wu, IEEE T-MTT 57(12), 2009;
B. Gustavsen, A. Semlyen, IEEE T-PWRD 14(3), 1999; B. Gustavsen, IEEE T-PWRD 21(3), 2006.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from tunekit.filters.extraction import ExtractionError, Topology
from tunekit.filters.synthesis import fold_with_rotation

_COMPLEX = torch.complex128
_REAL = torch.float64
# (a, b) moves, rad, of the extra starts around each port phase
_NUDGES = ((0.0, 0.0), (0.0, -0.05), (0.0, 0.05), (0.2, 0.0), (-0.2, 0.0))


@dataclass
class RationalStart:
    """What ``rational_start`` found, one row per sweep.

    Attributes:
        matrix: ``(n, N+2, N+2)`` the folded (or rotated) matrix on the topology, entries it lacks dropped.
        loss: ``(n, N)`` resonator loss ``g = 1/(FBW Qu)`` (one value per sweep, repeated).
        phase: ``(n, 4)`` port phase loading ``a1, b1, a2, b2``, rad, as ``extract`` reads it (not wrapped:
            ``a1 + a2`` modulo 4 pi carries the sign of S21).
        fit_rms: ``(n,)`` rms ``|S_fit - S_meas|`` (linear) of the polished rational fit (the transversal matrix
            with its loss and phase loading) over S11, S21 (, S22) at the fitted points.
        dropped: ``(n,)`` rms of the entries of the folded (or rotated) matrix the topology does not hold.
        folded: ``(n, N+2, N+2)`` the folded canonical matrix (same response as ``transversal``).
        transversal: ``(n, N+2, N+2)`` the transversal matrix of the fit.
        fractional_bandwidth: ``BW / f0``.
    """

    matrix: torch.Tensor
    loss: torch.Tensor
    phase: torch.Tensor
    fit_rms: torch.Tensor
    dropped: torch.Tensor
    folded: torch.Tensor
    transversal: torch.Tensor
    fractional_bandwidth: float

    @property
    def q_unloaded(self) -> torch.Tensor:
        """``(n, N)`` unloaded Q of each resonator (inf where the loss is 0)."""
        return 1.0 / (self.fractional_bandwidth * self.loss.clamp_min(0.0))


@dataclass
class VectorFit:
    """A common-pole rational fit ``f_c(s) = d_c + sum_k r_ck / (s - q_k)``, one row per sweep.

    Attributes:
        poles: ``(n, N)`` complex ``q_k`` (left half plane).
        residues: ``(n, C, N)`` complex ``r_ck``.
        constant: ``(n, C)`` complex ``d_c``.
        rms: ``(n,)`` rms ``|f_c - data|`` over the curves and points.
    """

    poles: torch.Tensor
    residues: torch.Tensor
    constant: torch.Tensor
    rms: torch.Tensor

    def __call__(self, s: torch.Tensor) -> torch.Tensor:
        """``(n, C, P)`` the fitted curves at ``s`` ``(P,)``."""
        basis = 1.0 / (s[None, :, None] - self.poles[:, None, :])
        return torch.einsum("npk,nck->ncp", basis, self.residues) + self.constant[..., None]


def folded_pattern(size: int) -> list[tuple[int, int]]:
    """``(i, j)``, ``i <= j``: the entries the folded canonical form of a ``size x size`` matrix may hold
    (every self coupling, the main line, ``(i, N+1-i)`` and ``(i, N+2-i)``; rows 0 = S, N+1 = L)."""
    n = size - 2
    out = {(k, k) for k in range(1, n + 1)} | {(k, k + 1) for k in range(size - 1)}
    out |= {(min(i, n + 1 - i), max(i, n + 1 - i)) for i in range(0, n + 2) if 2 * i != n + 1}
    out |= {(min(i, n + 2 - i), max(i, n + 2 - i)) for i in range(1, n + 2) if 2 * i != n + 2}
    return sorted(out)


def port_phase(frequencies_mhz: torch.Tensor, s11: torch.Tensor, s22: torch.Tensor | None = None, *,
               passband_mhz: tuple[float, float], order: int, far_lam: float = 2.0,
               min_reflection: float = 0.9) -> torch.Tensor:
    """``(n, 4)`` port phase loading ``a1, b1, a2, b2`` (rad) from the skirts (step 1 of the module docstring).

    The number of turns between the skirts is the last one whose de-embedded reflection a rational fit
    of order ``order`` follows; ``rational_start`` also tries the one before it, and its fit refines both.
    ``a`` is returned in ``(-pi, pi]``. Without S22, ``a2, b2 = a1, b1``.

    Args:
        frequencies_mhz: ``(P,)`` sweep frequencies, MHz.
        s11: ``(n, P)`` complex measured S11.
        s22: ``(n, P)`` complex measured S22, or None.
        passband_mhz: ``(f1, f2)``, MHz.
        order: number of resonators N.
        far_lam: ``|lam|`` beyond which the asymptotic form is fitted.
        min_reflection: smallest ``|S|`` of a point fitted.
    """
    f, lam, x, _ = _plan(frequencies_mhz, passband_mhz, s11.device)
    out = torch.zeros(s11.shape[0], 4, dtype=_REAL, device=s11.device)
    for k, s in ((0, s11), (2, s22)):
        if s is None:
            out[:, 2:] = out[:, :2]
            continue
        shortlist = _phase_shortlist(lam, x, torch.as_tensor(s).to(_COMPLEX), order, far_lam, min_reflection)
        out[:, k] = _wrap(shortlist[:, 0, 0])
        out[:, k + 1] = shortlist[:, 0, 1]
    return out


def remove_phase(frequencies_mhz: torch.Tensor, s11, s21, s22, phase: torch.Tensor, passband_mhz):
    """``(S11, S21, S22)`` ``(n, P)`` with the port phase loading ``phase`` ``(n, 4)`` divided out (S22 may be None)."""
    _, _, x, _ = _plan(frequencies_mhz, passband_mhz, phase.device)
    a1, b1, a2, b2 = (phase[:, k, None] for k in range(4))
    out11 = s11 * torch.exp(1j * (a1 + b1 * x))
    out21 = s21 * torch.exp(0.5j * ((a1 + a2) + (b1 + b2) * x))
    out22 = None if s22 is None else s22 * torch.exp(1j * (a2 + b2 * x))
    return out11, out21, out22


def vector_fit(s: torch.Tensor, data: torch.Tensor, num_poles: int, *, poles: torch.Tensor | None = None,
               iterations: int = 10) -> VectorFit:
    """Relaxed vector fitting of ``C`` curves with common poles and a constant, batched over sweeps.

    Args:
        s: ``(P,)`` complex points (``j lam``).
        data: ``(n, C, P)`` complex curves.
        num_poles: N.
        poles: ``(n, N)`` starting poles (default ``_starting_poles``).
        iterations: pole relocations.
    """
    n, _, num_points = data.shape
    q = (_starting_poles(n, num_poles, data.device) if poles is None else poles).to(_COMPLEX)
    ones = torch.ones(n, num_points, 1, dtype=_COMPLEX, device=data.device)
    # the relaxation fixes the scale of sigma = d + sum r / (s - q): sum over the points = P
    beta = (data.abs().pow(2).sum(dim=(1, 2)).sqrt() / num_points).clamp_min(1e-12)
    for _ in range(iterations):
        basis = torch.cat((1.0 / (s[None, :, None] - q[:, None, :]), ones), dim=2)  # (n, P, N+1)
        left = basis[:, None].expand(-1, data.shape[1], -1, -1)
        # QR per curve eliminates the curve's own residues: what is left constrains sigma alone
        r = torch.linalg.qr(torch.cat((left, -data[..., None] * left), dim=3), mode="r").R
        block = r[:, :, num_poles + 1 :, num_poles + 1 :].reshape(n, -1, num_poles + 1)
        system = torch.cat((block, beta[:, None, None] * basis.sum(dim=1, keepdim=True)), dim=1)
        rhs = torch.zeros(n, system.shape[1], 1, dtype=_COMPLEX, device=data.device)
        rhs[:, -1, 0] = beta * num_points
        q = _relocate(q, torch.linalg.lstsq(system, rhs).solution[..., 0])
    basis = torch.cat((1.0 / (s[None, :, None] - q[:, None, :]), ones), dim=2)
    x = torch.linalg.lstsq(basis[:, None].expand(-1, data.shape[1], -1, -1), data[..., None]).solution[..., 0]
    fit = VectorFit(q, x[..., :num_poles], x[..., num_poles], torch.zeros(n, dtype=_REAL, device=data.device))
    fit.rms = (fit(s) - data).abs().pow(2).mean(dim=(1, 2)).sqrt()
    return fit


def admittance_poles(s: torch.Tensor, data: torch.Tensor, num_poles: int, *, poles: torch.Tensor | None = None,
                     iterations: int = 20) -> torch.Tensor:
    """``(n, N)`` poles of the admittance ``y = 2 (I - S~)^-1 - I`` of de-embedded sweeps (step 2).

    The model ``y = sum_k R_k / (s - p_k) + D + s H`` has the proportional term ``s H`` to take up a port
    delay the skirts got wrong: without it a few poles go to stand in for it and the rest are poor.

    Args:
        s: ``(P,)`` complex ``j lam``.
        data: ``(n, 3, P)`` de-embedded ``S11, S~21 = -S21, S22``.
        num_poles: N.
        poles: ``(n, N)`` starting poles (default ``_starting_poles``).
        iterations: pole relocations.
    """
    n, _, num_points = data.shape
    q = (_starting_poles(n, num_poles, data.device) if poles is None else poles).to(_COMPLEX)
    b11, b12, b22 = 1.0 - data[:, 0], -data[:, 1], 1.0 - data[:, 2]  # B = I - S~
    c = torch.cat((1.0 + data[:, 0], data[:, 1], data[:, 1], 1.0 + data[:, 2]), dim=1)  # C = I + S~, rows 11 12 21 22
    ones = torch.ones(n, num_points, 1, dtype=_COMPLEX, device=data.device)
    slope = s[None, :, None].expand(n, -1, 1)
    beta = (c.abs().pow(2).sum(dim=1).sqrt() / num_points).clamp_min(1e-12)
    for _ in range(iterations):
        basis = torch.cat((1.0 / (s[None, :, None] - q[:, None, :]), ones), dim=2)  # (n, P, N+1)
        numerator = _admittance_columns(b11, b12, b22, torch.cat((basis, slope), dim=2))  # B (sigma y): (n, 4P, 3N+6)
        sigma = -c[..., None] * basis.repeat(1, 4, 1)  # - sigma C: (n, 4P, N+1)
        constraint = torch.cat((torch.zeros(n, 1, numerator.shape[2], dtype=_COMPLEX, device=data.device),
                                beta[:, None, None] * basis.sum(dim=1, keepdim=True)), dim=2)
        system = torch.cat((torch.cat((numerator, sigma), dim=2), constraint), dim=1)
        rhs = torch.zeros(n, system.shape[1], 1, dtype=_COMPLEX, device=data.device)
        rhs[:, -1, 0] = beta * num_points
        q = _relocate(q, _least_squares(system, rhs)[:, -num_poles - 1 :])
    return q


def _least_squares(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(n, u)`` least-squares solutions of ``a x = b`` (``(n, m, u)``, ``(n, m, 1)``) by the normal equations with
    the columns scaled to unit norm: a tenth of the time of a batched complex QR, and accurate enough
    for a pole relocation (``cond(a)`` of a few 1e4 at most here)."""
    scale = torch.linalg.vector_norm(a, dim=1).clamp_min(1e-300)  # (n, u)
    scaled = a / scale[:, None, :]
    normal = scaled.mH @ scaled
    normal = normal + 1e-13 * torch.eye(a.shape[2], dtype=a.dtype, device=a.device)
    return torch.linalg.solve(normal, scaled.mH @ b)[..., 0] / scale


def residues_from_poles(s: torch.Tensor, data: torch.Tensor, poles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The transversal matrix whose admittance has these poles and explains ``data`` best, and the port
    phase loading the de-embedding left.

    ``y = sum_k R_k / (s - p_k) + j M_pp + s H`` with real 2 x 2 ``R_k`` and real ``M_pp`` (``M_SS``, ``M_SL``,
    ``M_LL``) and ``H = diag(h_1, h_2)``: linear least squares on ``(I - S~) y = I + S~``, each ``R_k`` then
    replaced by its closest ``c_k c_k^T`` (``c_Sk >= 0``). A port phase ``e_i = da_i + db_i x`` left in the
    sweep changes ``y`` by ``-j (e_i / 2)(y E_i y - E_i)``, whose part away from the passband is
    ``j (da_i / 2 + db_i s / 4) E_i`` (``x ~ lam / 2``): so ``M_SS, M_LL`` and ``H`` read ``da = 2 atan M_ii``,
    ``db = 4 h_i`` and are not part of the matrix.

    Args:
        s: ``(P,)`` complex ``j lam``.
        data: ``(n, 3, P)`` de-embedded ``S11, S~21 = -S21, S22``.
        poles: ``(n, N)`` complex ``p_k = -g_k - j mu_k``.

    Returns:
        ``(transversal (n, N+2, N+2), left (n, 4))``: ``left`` = ``da1, db1, da2, db2``, rad, to add to the
        phase loading that was divided out.
    """
    n, order = poles.shape
    b11, b12, b22 = 1.0 - data[:, 0], -data[:, 1], 1.0 - data[:, 2]
    phi = torch.cat((1.0 / (s[None, :, None] - poles[:, None, :]), s[None, :, None].expand(n, -1, 1)), dim=2)
    zero = torch.zeros_like(b11)
    # (B y)_ab, rows ab = 11, 12, 21, 22, per unit j M_SS, j M_SL, j M_LL
    constant = 1j * torch.stack((torch.cat((b11, zero, b12, zero), dim=1), torch.cat((b12, b11, b22, b12), dim=1),
                                 torch.cat((zero, b12, zero, b22), dim=1)), dim=-1)
    design = torch.cat((_admittance_columns(b11, b12, b22, phi), constant), dim=2)
    rhs = torch.cat((1.0 + data[:, 0], data[:, 1], data[:, 1], 1.0 + data[:, 2]), dim=1)
    solution = torch.linalg.lstsq(torch.cat((design.real, design.imag), dim=1),
                                  torch.cat((rhs.real, rhs.imag), dim=1)[..., None]).solution[..., 0]
    k = order + 1  # the columns of each entry: N residues, then the slope
    r11, r21, r22 = solution[:, :order], solution[:, k : k + order], solution[:, 2 * k : 2 * k + order]
    value, vector = torch.linalg.eigh(torch.stack((torch.stack((r11, r21), -1), torch.stack((r21, r22), -1)), -2))
    c = vector[..., :, 1] * value[..., 1, None].clamp_min(0.0).sqrt()  # (n, N, 2)
    c = c * torch.where(c[..., :1] < 0, -1.0, 1.0)
    m_ss, m_sl, m_ll = solution[:, -3], solution[:, -2], solution[:, -1]
    # exactly, a constant y_ii = j m is the phase 2 atan(m) of S_ii at infinity
    h1, h2 = solution[:, order], solution[:, 3 * k - 1]
    left = torch.stack((2.0 * torch.atan(m_ss), 4.0 * h1, 2.0 * torch.atan(m_ll), 4.0 * h2), dim=1)
    return _transversal(-poles.imag, c[..., 0], c[..., 1], m_sl), left


class TransversalModel:
    """Measured S-parameters of a transversal matrix with one loss and a port phase loading.

    Parameters ``(n, 3N + 6)``: ``mu_k = M_kk`` (N), ``M_Sk`` (N), ``M_kL`` (N), the loss ``g``, ``M_SL`` and
    ``a1, b1, a2, b2``. The response is the code's model folded onto the ports:
    ``Z = M_pp - sum_k c_k c_k^T / (lam + mu_k - j g)``, ``[A^-1]_pp = X = (Z - jI)^-1``.

    Args:
        lam: ``(P,)`` normalised frequencies.
        x: ``(P,)`` ``(f - f0) / BW``.
        order: N.
        curves: 2 (S11, S21) or 3 (S11, S21, S22).
    """

    def __init__(self, lam: torch.Tensor, x: torch.Tensor, order: int, curves: int):
        self.lam, self.x, self.order, self.curves = lam, x, order, curves

    def valid(self, p: torch.Tensor) -> torch.Tensor:
        """``(n,)`` the loss is not negative."""
        return self.split(p)[3] >= 0

    def split(self, p: torch.Tensor):
        """``(mu, M_Sk, M_kL, g, M_SL, phase)`` of ``p`` ``(n, 3N + 6)``."""
        n = self.order
        return p[:, :n], p[:, n : 2 * n], p[:, 2 * n : 3 * n], p[:, 3 * n], p[:, 3 * n + 1], p[:, 3 * n + 2 :]

    def pack(self, matrix: torch.Tensor, loss: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
        """``p`` of ``(n, N+2, N+2)`` transversal matrices, ``(n,)`` losses and ``(n, 4)`` phase loadings."""
        return torch.cat((torch.diagonal(matrix, dim1=1, dim2=2)[:, 1:-1], matrix[:, 0, 1:-1], matrix[:, -1, 1:-1],
                          loss[:, None], matrix[:, 0, -1:], phase), dim=1)

    def matrix(self, p: torch.Tensor) -> torch.Tensor:
        """``(n, N+2, N+2)`` the transversal matrices of ``p``."""
        mu, cs, cl, _, msl, _ = self.split(p)
        return _transversal(mu, cs, cl, msl)

    def __call__(self, p: torch.Tensor, jacobian: bool):
        """``(n, C, P)`` curves (S11, S21, S22) and ``(n, C, P, q)`` their derivatives (or None)."""
        mu, cs, cl, g, msl, phase = self.split(p)
        d = 1.0 / (self.lam[None, :, None] + mu[:, None, :] - 1j * g[:, None, None])  # (n, P, N)
        z11 = -(cs[:, None] ** 2 * d).sum(-1)
        z12 = msl[:, None] - (cs[:, None] * cl[:, None] * d).sum(-1)
        z22 = -(cl[:, None] ** 2 * d).sum(-1)
        det = (z11 - 1j) * (z22 - 1j) - z12**2
        x11, x12, x22 = (z22 - 1j) / det, -z12 / det, (z11 - 1j) / det
        a1, b1, a2, b2 = (phase[:, k, None] for k in range(4))
        e11 = torch.exp(-1j * (a1 + b1 * self.x))
        e21 = torch.exp(-0.5j * ((a1 + a2) + (b1 + b2) * self.x))
        e22 = torch.exp(-1j * (a2 + b2 * self.x))
        curves = [(1.0 + 2j * x11) * e11, -2j * x12 * e21, (1.0 + 2j * x22) * e22][: self.curves]
        out = torch.stack(curves, dim=1)
        if not jacobian:
            return out, None
        x11, x12, x22 = x11[..., None], x12[..., None], x22[..., None]

        def dx(alpha, beta, gamma):  # dX = -X dZ X for dZ = [[alpha, beta], [beta, gamma]]
            return (-(x11**2 * alpha + 2 * x11 * x12 * beta + x12**2 * gamma),
                    -(x11 * x12 * alpha + (x11 * x22 + x12**2) * beta + x12 * x22 * gamma),
                    -(x12**2 * alpha + 2 * x12 * x22 * beta + x22**2 * gamma))

        cs3, cl3, d2 = cs[:, None], cl[:, None], d**2
        zero, one = torch.zeros_like(d), torch.ones_like(x11)
        sq = (cs3**2 * d2, cs3 * cl3 * d2, cl3**2 * d2)
        parts = [dx(*sq),  # mu_k
                 dx(-2 * cs3 * d, -cl3 * d, zero),  # M_Sk
                 dx(zero, -cs3 * d, -2 * cl3 * d),  # M_kL
                 dx(*(-1j * t.sum(-1, keepdim=True) for t in sq)),  # g
                 dx(0 * one, one, 0 * one)]  # M_SL
        d11, d12, d22 = (torch.cat([q[k] for q in parts], -1) for k in range(3))
        xx = self.x[None, :, None]

        def phase_terms(curve, w1, w2):
            c = curve[..., None]
            return torch.cat((-1j * w1 * c, -1j * w1 * xx * c, -1j * w2 * c, -1j * w2 * xx * c), dim=-1)

        jac = [torch.cat((2j * d11 * e11[..., None], phase_terms(curves[0], 1.0, 0.0)), -1),
               torch.cat((-2j * d12 * e21[..., None], phase_terms(curves[1], 0.5, 0.5)), -1)]
        if self.curves >= 3:
            jac.append(torch.cat((2j * d22 * e22[..., None], phase_terms(curves[2], 0.0, 1.0)), -1))
        return out, torch.stack(jac, dim=1)


def polish(model: TransversalModel, p: torch.Tensor, data: torch.Tensor, iterations: int = 60,
           tolerance: float = 1e-10) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched Levenberg-Marquardt on ``sum |S(p) - data|^2`` (``p`` ``(n, q)``, ``data`` ``(n, C, P)``), steps kept
    where ``model.valid``. Returns ``(p, rms)``, ``rms`` ``(n,)`` the rms complex residual."""
    n, q = p.shape
    damping = torch.full((n,), 1e-3, dtype=_REAL, device=p.device)
    curves, jac = model(p, True)
    r = curves - data
    cost = (r.abs() ** 2).sum(dim=(1, 2))
    eye = torch.eye(q, dtype=_REAL, device=p.device)
    done = torch.zeros(n, dtype=torch.bool, device=p.device)
    for _ in range(iterations):
        rows = (~done).nonzero().flatten()
        if rows.numel() == 0:
            break
        jw = jac[rows].reshape(rows.numel(), -1, q)
        jtj = (jw.conj().transpose(1, 2) @ jw).real
        jtr = (jw.conj().transpose(1, 2) @ r[rows].reshape(rows.numel(), -1, 1)).real[..., 0]
        diag = torch.diagonal(jtj, dim1=1, dim2=2).clamp_min(1e-12)
        da = damping[rows]
        step = -torch.linalg.solve(jtj + da[:, None, None] * torch.diag_embed(diag) + 1e-15 * eye, jtr)
        trial = p[rows] + step
        t_curves, t_jac = model(trial, True)
        t_r = t_curves - data[rows]
        t_cost = (t_r.abs() ** 2).sum(dim=(1, 2))
        better = (t_cost < cost[rows]) & torch.isfinite(t_cost) & model.valid(trial)
        gain = (cost[rows] - t_cost) / cost[rows].clamp_min(1e-300)
        p = p.index_copy(0, rows, torch.where(better[:, None], trial, p[rows]))
        r = r.index_copy(0, rows, torch.where(better[:, None, None], t_r, r[rows]))
        jac = jac.index_copy(0, rows, torch.where(better[:, None, None, None], t_jac, jac[rows]))
        cost = cost.index_copy(0, rows, torch.where(better, t_cost, cost[rows]))
        damping = damping.index_copy(0, rows, torch.where(better, (da / 3).clamp_min(1e-9), da * 4))
        done = done.index_copy(0, rows, (better & (gain < tolerance)) | (da > 1e12))
    return p, (cost / data[0].numel()).sqrt()


def rotate_to_topology(matrix: np.ndarray, topology: Topology, *, starts: int = 8, seed: int = 0,
                       iterations: int = 200) -> tuple[np.ndarray, float]:
    """The rotation of ``matrix``'s resonator nodes that leaves least outside ``topology``.

    Least squares over orthogonal ``R = exp(K)`` (``K`` skew on the resonator block, so the response is
    kept): minimise the sum of squares of ``R M R^T`` outside the topology by L-BFGS from the identity
    and ``starts - 1`` random rotations; the best is kept.

    Returns:
        ``(R M R^T, rms of its entries outside the topology)`` (upper triangle, S and L self terms included).
    """
    size = matrix.shape[0]
    outside = torch.ones(size, size, dtype=torch.bool)
    rows, cols = topology.index()
    outside[rows, cols] = outside[cols, rows] = False
    outside[range(1, size - 1), range(1, size - 1)] = False
    m = torch.as_tensor(matrix, dtype=_REAL)
    upper = torch.triu_indices(size - 2, size - 2, offset=1) + 1
    generator = torch.Generator().manual_seed(seed)

    def rotation(theta):
        k = torch.zeros(size, size, dtype=_REAL)
        k[upper[0], upper[1]] = theta
        return torch.linalg.matrix_exp(k - k.T)

    best = (math.inf, m)
    for start in range(starts):
        theta = torch.zeros(upper.shape[1], dtype=_REAL)
        if start > 0:
            theta = math.pi * torch.randn(upper.shape[1], generator=generator, dtype=_REAL)
        theta.requires_grad_(True)
        optimiser = torch.optim.LBFGS([theta], max_iter=iterations, tolerance_grad=1e-15, tolerance_change=1e-18,
                                      history_size=50, line_search_fn="strong_wolfe")

        def cost():
            optimiser.zero_grad()
            r = rotation(theta)
            value = ((r @ m @ r.T)[outside] ** 2).sum()
            value.backward()
            return value

        with torch.enable_grad():
            optimiser.step(cost)
        with torch.no_grad():
            r = rotation(theta)
            rotated = r @ m @ r.T
            value = float((rotated[outside] ** 2).sum())
        if value < best[0]:
            best = (value, rotated)
    count = max(1, int(torch.triu(outside).sum()))
    rotated = best[1].numpy()
    return 0.5 * (rotated + rotated.T), math.sqrt(best[0] / 2.0 / count)


def rational_start(frequencies_mhz: torch.Tensor, s11: torch.Tensor, s21: torch.Tensor, s22: torch.Tensor | None, *,
                   passband_mhz: tuple[float, float], topology: Topology | None = None, order: int | None = None,
                   fit_window_mhz: tuple[float, float] | None = None, phase: torch.Tensor | None = None,
                   iterations: int = 80, max_points: int | None = None, starts_per_phase: int = 1) -> RationalStart:
    """A coupling matrix, resonator loss and port phase loading from sweeps alone (no design).

    Args:
        frequencies_mhz: ``(P,)`` sweep frequencies, MHz.
        s11: ``(n, P)`` complex measured S11.
        s21: ``(n, P)`` complex measured S21.
        s22: ``(n, P)`` complex measured S22, or None (the admittance fit then takes the lossless ``S22 =
            -conj(S11) S21 / conj(S21)``, and the polish fits S11 and S21 only).
        passband_mhz: ``(f1, f2)``, MHz: fixes ``lam`` and ``x``.
        topology: the entries to keep (default: the whole folded form).
        order: number of resonators N (default: the topology's; one of the two is needed).
        fit_window_mhz: ``(low, high)``: the fits use only these frequencies (the port phase's skirts
            are taken from the whole sweep).
        phase: ``(n, 4)`` a known port phase loading to start from instead of the skirts' estimates.
        iterations: Levenberg-Marquardt iterations of the polish.
        max_points: the fits use at most this many of the window's points, evenly spread (default
            ``max(128, 8 N)``; the cost of the admittance fit grows with points x (4N)^2, and the LM that
            refines the start fits every point: on the 200 CST sweeps 128 points give every fit the same S11 and
            S21 rms, to 0.001 dB, as 256).
        starts_per_phase: starts per shortlisted (or given) port phase: the phase itself, then with both
            ports' delays moved by -0.05 and +0.05 rad and their offsets by +0.2 and -0.2 rad (up to 5).

    Returns:
        ``RationalStart``; ``extract(..., start=rs.matrix, start_phase=rs.phase, start_loss=rs.loss)`` refines it.
    """
    if topology is None and order is None:
        raise ExtractionError("rational_start needs the number of resonators: give order= or topology=")
    order = topology.order if order is None else int(order)
    if topology is not None and topology.order != order:
        raise ExtractionError(f"order = {order} does not match the topology's {topology.order} resonators")
    if s21 is None:
        raise ExtractionError("rational_start needs S21 as well as S11 (a 1-port sweep does not determine the matrix)")
    device = torch.as_tensor(s11).device
    f, lam, x, fbw = _plan(frequencies_mhz, passband_mhz, device)
    s11, s21 = (torch.as_tensor(t, device=device).to(_COMPLEX) for t in (s11, s21))
    measured22 = s22 is not None
    # lossless S22 where it was not measured: it carries port 2's loading as S21 and S11 imply it
    s22 = torch.as_tensor(s22, device=device).to(_COMPLEX) if measured22 else -s11.conj() * s21 / s21.conj()
    n = s11.shape[0]
    window = torch.ones_like(f, dtype=torch.bool)
    if fit_window_mhz is not None:
        window = (f >= fit_window_mhz[0]) & (f <= fit_window_mhz[1])
    if int(window.sum()) < 4 * order:
        raise ExtractionError(f"the fit window holds {int(window.sum())} points; a rational fit of order {order} "
                              f"needs at least {4 * order} (widen fit_window_mhz or sweep more points)")
    inside = window.nonzero().flatten()
    max_points = max(128, 8 * order) if max_points is None else int(max_points)
    if inside.numel() > max_points:
        window = torch.zeros_like(window)
        window[inside[torch.linspace(0, inside.numel() - 1, max_points, device=device).round().long()]] = True

    # starts: the shortlisted port phases, 2 x 2 pairs (2 without S22), or the given one
    if phase is not None:
        starts = torch.as_tensor(phase, dtype=_REAL, device=device).expand(n, 4)[:, None]
    else:
        one = _phase_shortlist(lam, x, s11, order, window)  # (n, 2, 2)
        two = _phase_shortlist(lam, x, s22, order, window)  # S22 lossless where not measured
        starts = torch.cat((one[:, :, None].expand(-1, -1, two.shape[1], -1),
                            two[:, None].expand(-1, one.shape[1], -1, -1)), dim=3).reshape(n, -1, 4)
    # which basin the polish reaches depends on details of its start (on EM sweeps more than on
    # simulated ones): each phase is also tried with both ports' offsets and delays moved a little
    nudge = torch.tensor(_NUDGES[:starts_per_phase], dtype=_REAL, device=device)  # (J, 2): a, b
    starts = (starts[:, :, None] + nudge.repeat(1, 2)[None, None]).reshape(n, -1, 4)
    curves = 3 if measured22 else 2
    fits = _StartFits(f[window], lam[window], x[window], torch.stack((s11, s21, s22), dim=1)[..., window],
                      order, curves, passband_mhz)
    p, rms = fits.best(starts, iterations)
    # a start that lands in a wrong basin is rare and depends on the start's details: where the
    # fit stays well above what a free rational fit of the same order reaches, nearby starts
    # (the port delays moved by a tenth of a bandwidth) try again
    floor = vector_fit(fits.s, fits.deembedded(p[:, -4:]), order).rms
    retry = (rms > 2.0 * floor).nonzero().flatten()
    if retry.numel() > 0:
        nudge = 0.15 * torch.tensor([[0, 1, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1], [0, 0, 0, -1]], dtype=_REAL, device=device)
        p2, rms2 = fits.best(p[retry, None, -4:] + nudge[None], iterations, rows=retry)
        better = rms2 < rms[retry]
        p = p.index_copy(0, retry, torch.where(better[:, None], p2, p[retry]))
        rms = rms.index_copy(0, retry, torch.where(better, rms2, rms[retry]))
    model = fits.model

    transversal = model.matrix(p)
    _, _, _, loss, _, phase_out = model.split(p)
    phase_out = phase_out.clone()
    size = order + 2
    entries = set(folded_pattern(size)) if topology is None else set(topology.entries)
    # the folded form maps onto a topology whose entries all lie in its pattern; others need a rotation search
    folded_only = entries <= set(folded_pattern(size))
    keep = torch.zeros(size, size, dtype=torch.bool, device=device)
    for i, j in entries:
        keep[i, j] = keep[j, i] = True
    folded = torch.empty_like(transversal)
    matrix = torch.empty_like(transversal)
    dropped = torch.zeros(n, dtype=_REAL, device=device)
    pattern = torch.zeros(size, size, dtype=torch.bool, device=device)
    for i, j in folded_pattern(size):
        pattern[i, j] = True
    for row in range(n):
        m_fold, rotation = fold_with_rotation(transversal[row].cpu().numpy(), tolerance=0.0)
        if rotation[-1, -1] < 0:
            phase_out[row, 2] += 2.0 * math.pi  # the load's sign flipped, and with it S21
        folded[row] = torch.as_tensor(m_fold, dtype=_REAL, device=device)
        if folded_only:
            full = folded[row]
            lost = torch.triu(pattern & ~keep)
            dropped[row] = full[lost].pow(2).mean().sqrt() if bool(lost.any()) else 0.0
        else:
            rotated, dropped[row] = rotate_to_topology(m_fold, topology)
            full = torch.as_tensor(rotated, dtype=_REAL, device=device)
        matrix[row] = torch.where(keep, full, torch.zeros_like(full))
    return RationalStart(matrix, loss[:, None].expand(-1, order).clone(), phase_out, rms, dropped, folded, transversal, fbw)


class _StartFits:
    """Steps 2 and 3 for a batch of starting port phases: de-embed, admittance poles, residues, polish."""

    def __init__(self, f, lam, x, data, order, curves, passband_mhz, refinements: int = 2):
        self.f, self.order, self.curves, self.passband_mhz = f, order, curves, passband_mhz
        self.refinements = refinements
        self.s = 1j * lam.to(_COMPLEX)
        self.data = data  # (n, 3, P) measured S11, S21, S22 (S22 lossless where not measured)
        self.model = TransversalModel(lam, x, order, curves)

    def deembedded(self, phase: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``(m, 3, P)`` ``S11, S~21, S22`` of ``rows`` (default all, one per row of ``phase``) with ``phase`` divided out."""
        data = self.data if rows is None else self.data[rows]
        d11, d21, d22 = remove_phase(self.f, data[:, 0], data[:, 1], data[:, 2], phase, self.passband_mhz)
        return torch.stack((d11, -d21, d22), dim=1)

    def best(self, starts: torch.Tensor, iterations: int, rows: torch.Tensor | None = None):
        """``(p, rms)`` of the best of ``starts`` ``(m, K, 4)`` for each of the ``rows`` (default all): every start
        a short polish, the best a long one."""
        rows = torch.arange(starts.shape[0], device=starts.device) if rows is None else rows
        m, k = starts.shape[:2]
        index = rows.repeat_interleave(k)
        phase = starts.reshape(m * k, 4)
        data = self.data[index, : self.curves]
        poles, start, start_rms = None, None, None
        # the phase the de-embedding left, read off the admittance fit, is divided out and the fit
        # redone (the skirts' delays are off by a few hundredths, which a start survives badly); the
        # round whose start explains the sweep best is kept (first-order: a large error may not shrink)
        for refinement in range(self.refinements + 1):
            poles = admittance_poles(self.s, self.deembedded(phase, index), self.order, poles=poles,
                                     iterations=20 if refinement == 0 else 5)
            transversal, left = residues_from_poles(self.s, self.deembedded(phase, index), poles)
            trial = self.model.pack(transversal, (-poles.real).mean(dim=1).clamp_min(0.0), phase)
            trial_rms = (self.model(trial, False)[0] - data).abs().pow(2).mean(dim=(1, 2)).sqrt()
            better = torch.isfinite(trial_rms) if start is None else trial_rms < start_rms
            start = trial if start is None else torch.where(better[:, None], trial, start)
            start_rms = trial_rms if start_rms is None else torch.where(better, trial_rms, start_rms)
            phase = phase + left
        p, rms = polish(self.model, start, data, iterations=max(10, iterations // 4))
        # two per row go on: the best fit, and of those nearly as good the one with the weakest port
        # couplings (a port delay too small by a turn is mimicked by a resonator coupled to that port
        # many times more strongly than a filter's: a phase shifter, as good a fit, not the filter)
        rms, port = rms.reshape(m, k), self.port_coupling(p).reshape(m, k)
        offset = k * torch.arange(m, device=starts.device)
        near = rms <= 2.0 * rms.min(dim=1, keepdim=True).values
        pick = torch.cat((rms.argmin(dim=1) + offset, torch.where(near, port, math.inf).argmin(dim=1) + offset))
        p, rms = polish(self.model, p[pick], data[pick], iterations=iterations)
        p, rms, port = p.reshape(2, m, -1), rms.reshape(2, m), self.port_coupling(p).reshape(2, m)
        plausible = (rms[1] <= 1.5 * rms[0]) & (port[1] < port[0])
        return torch.where(plausible[:, None], p[1], p[0]), torch.where(plausible, rms[1], rms[0])

    def port_coupling(self, p: torch.Tensor) -> torch.Tensor:
        """``(n,)`` the stronger of the two port couplings, ``max(sum_k M_Sk^2, sum_k M_kL^2)`` (``M_S1^2``, ``M_NL^2``
        of the folded form)."""
        _, cs, cl, _, _, _ = self.model.split(p)
        return torch.maximum(cs.pow(2).sum(dim=1), cl.pow(2).sum(dim=1))


def _phase_shortlist(lam, x, s, order, window=None, far_lam: float = 2.0, min_reflection: float = 0.9) -> torch.Tensor:
    """``(n, 2, 2)`` ``(a, b)`` of the last number of turns between the skirts whose de-embedded reflection a
    rational fit of order ``order`` follows (on the points ``window``), and of the one before it (step 1)."""
    n = s.shape[0]
    coef = _skirt_fits(lam, x, s, far_lam, min_reflection, turns=range(-2, order + 3))  # (n, J, 3)
    j = coef.shape[1]
    window = torch.ones_like(lam, dtype=torch.bool) if window is None else window
    trial = s[:, None, window] * torch.exp(1j * (coef[..., 0, None] + coef[..., 1, None] * x[window]))
    rms = vector_fit(1j * lam[window].to(_COMPLEX), trial.reshape(n * j, 1, -1), order).rms.reshape(n, j)
    # the turns are in rising order, so the delays fall: "good" candidates from the first good one on
    good = rms <= 2.0 * rms.min(dim=1, keepdim=True).values
    first = torch.argmax(good.to(torch.int64), dim=1)
    index = torch.stack((first, (first - 1).clamp_min(0)), dim=1)
    return torch.gather(coef[..., :2], 1, index[..., None].expand(-1, -1, 2))


def _skirt_fits(lam, x, s, far_lam, min_reflection, turns) -> torch.Tensor:
    """``(n, J, 3)`` least-squares ``a, b, c`` of ``arg(-S) = -(a + b x) + c / lam`` on the skirts, one row per
    number of turns ``turns`` (J of them) added between the low and the high skirt."""
    threshold = min(far_lam, 0.8 * float(lam.abs().max()))
    angle = torch.angle(-s)
    step = torch.remainder(torch.diff(angle, dim=1) + math.pi, 2 * math.pi) - math.pi
    unwrapped = torch.cat((angle[:, :1], angle[:, :1] + torch.cumsum(step, dim=1)), dim=1)
    # each skirt: its points with |S| > min_reflection, and at least its 4 most reflecting ones (a
    # detuned unit on a narrow sweep may nowhere reach min_reflection on one side)
    size = s.abs()
    far = torch.zeros_like(size, dtype=torch.bool)
    for side in (lam <= -threshold, lam >= threshold):
        if bool(side.any()):
            level = size[:, side].topk(min(4, int(side.sum())), dim=1).values[:, -1].clamp_max(min_reflection)
            far |= side[None] & (size >= level[:, None])
    far = far.to(_REAL)  # (n, P)
    inverse = torch.where(lam.abs() >= threshold, 1.0 / torch.where(lam == 0, 1.0, lam), 0.0)
    basis = torch.stack((-torch.ones_like(x), -x, inverse), dim=1)  # (P, 3): unknowns a, b, c
    normal = torch.einsum("np,pa,pb->nab", far, basis, basis)
    ridge = 1e-9 * torch.diagonal(normal, dim1=1, dim2=2).sum(dim=1).clamp_min(1.0)
    normal = normal + ridge[:, None, None] * torch.eye(3, dtype=_REAL, device=s.device)
    shift = torch.as_tensor(list(turns), dtype=_REAL, device=s.device)
    values = unwrapped[:, None] + 2 * math.pi * shift[None, :, None] * (lam > 0).to(_REAL)  # (n, J, P)
    rhs = torch.einsum("np,pa,njp->nja", far, basis, values)
    return torch.linalg.solve(normal[:, None], rhs[..., None])[..., 0]


def _admittance_columns(b11, b12, b22, phi):
    """``(n, 4P, 3K)`` the columns of ``(B Y)_ab`` (rows ab = 11, 12, 21, 22, each over the P points) for a
    symmetric ``Y = sum_k R_k phi_k`` with unknowns ``R_11k``, ``R_21k``, ``R_22k`` (``phi`` ``(n, P, K)``)."""
    col = lambda t: t[..., None] * phi  # noqa: E731
    zero = torch.zeros_like(phi)
    rows = ((col(b11), col(b12), zero), (zero, col(b11), col(b12)), (col(b12), col(b22), zero), (zero, col(b12), col(b22)))
    return torch.cat([torch.cat(r, dim=-1) for r in rows], dim=1)


def _starting_poles(n: int, order: int, device) -> torch.Tensor:
    """``(n, N)`` poles spread over the band, ``Im s`` in [-1, 1], with damping 0.05."""
    spread = torch.linspace(-1.0, 1.0, order, dtype=_REAL, device=device)
    return torch.complex(torch.full_like(spread, -0.05), spread).expand(n, -1)


def _relocate(q: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """The zeros of ``sigma(s) = d + sum_k r_k / (s - q_k)`` (``sigma`` ``(n, N+1)`` = ``r, d``): the eigenvalues of
    ``diag(q) - 1 r^T / d``, those in the right half plane reflected into the left."""
    r, d = sigma[:, :-1], sigma[:, -1]
    d = torch.where(d.abs() < 1e-8, torch.full_like(d, 1e-8), d)
    zeros = torch.linalg.eigvals(torch.diag_embed(q) - (r / d[:, None])[:, None, :].expand(-1, q.shape[1], -1))
    return torch.where(zeros.real > 0, -zeros.conj(), zeros)


def _transversal(mu, cs, cl, msl) -> torch.Tensor:
    n, order = mu.shape
    m = torch.zeros(n, order + 2, order + 2, dtype=_REAL, device=mu.device)
    idx = torch.arange(1, order + 1, device=mu.device)
    m[:, idx, idx] = mu
    m[:, 0, 1:-1] = m[:, 1:-1, 0] = cs
    m[:, -1, 1:-1] = m[:, 1:-1, -1] = cl
    m[:, 0, -1] = m[:, -1, 0] = msl
    return m


def _plan(frequencies_mhz, passband_mhz, device):
    f = torch.as_tensor(frequencies_mhz, dtype=_REAL, device=device).reshape(-1)
    f1, f2 = float(passband_mhz[0]), float(passband_mhz[1])
    f0, bw = math.sqrt(f1 * f2), f2 - f1
    return f, (f0 / bw) * (f / f0 - f0 / f), (f - f0) / bw, bw / f0


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
