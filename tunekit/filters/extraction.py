"""The coupling matrix that explains a measured sweep: direct optimisation, batched over sweeps.

Model of a measurement (``docs/diagnosis.md``)::

    S11_meas = S11(M, g) exp(-j (a1 + b1 x))       S22_meas = S22(M, g) exp(-j (a2 + b2 x))
    S21_meas = S21(M, g) exp(-j ((a1 + a2) + (b1 + b2) x) / 2)

with ``S(M, g)`` the coupling-matrix response (``tunekit.filters.response``), ``g_k = 1/(FBW Qu_k)``
the resonator loss (one value or one per resonator), ``x = (f - f0) / BW`` and ``a, b`` the port phase
loading (``a = 2 theta``, ``b = 4 pi tau BW``). Two options cover what waveguide filters do over a
band: ``dispersion`` lets the couplings vary linearly across it, ``M_ij(x) = M_ij (1 + d x)`` with one
slope ``d`` for the inter-resonator couplings and one for the port couplings (and a source-load
leakage, when the topology has it); ``cutoff_mhz`` maps frequency through the guide wavelength
(``lam`` in ``u = sqrt(f^2 - fc^2)`` instead of ``f``: a waveguide resonator's phase length goes
with ``1 / lambda_g``). ``fit_window_mhz`` fits only where the narrowband model is meant to hold. The unknowns are the topology's entries of ``M`` (every
resonator's self coupling and the design's non-zero couplings, plus any extra ones asked for), ``g``
and the four phase terms. A centre-frequency offset is a common shift of every self coupling, so it is
not a separate unknown: it is read off the fitted diagonal (``frequency_offset_mhz``).

Method: Levenberg-Marquardt on the complex residual with the closed-form Jacobian
``d(A^-1) = -A^-1 dA A^-1`` (one (N+2) x (N+2) solve per frequency point gives the two port columns
of ``A^-1``, and every derivative is a product of two of their entries). A first stage weighs every
point alike (robust far from the solution); a second weighs each point by the trace noise (the
residual's component along ``S`` by the magnitude noise ``|S| sigma_dB``, the one across it by the
phase noise ``|S| sigma_deg``, each plus the floor) so the normalised residual reads in units of the
noise: about 1 for a model that explains the sweep, and a fit whose residual exceeds
``reliable_residual`` is flagged as not reliable. Sweeps measured through one fixture may share one
port phase loading (``shared_phase``): each sweep alone trades its port delays off against its end
resonators' tuning. Several starts (the design, then the design with random resonator detunings) run side
by side and the best is kept. Everything is batched: ``(n, P)`` sweeps in, ``(n, N+2, N+2)`` out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from tunekit.errors import TunekitError


class ExtractionError(TunekitError):
    """A sweep or a topology the extraction cannot work with."""


@dataclass(frozen=True)
class Topology:
    """Which entries of the ``(N+2) x (N+2)`` matrix are unknowns.

    Attributes:
        size: ``N + 2``.
        entries: ``(i, j)`` with ``i <= j``: every resonator's self coupling ``(k, k)``, then the couplings.
    """

    size: int
    entries: tuple[tuple[int, int], ...]

    @classmethod
    def of_design(cls, design: np.ndarray, extra: list[tuple[int, int]] | None = None) -> "Topology":
        """Every self coupling of the resonators, the non-zero couplings of ``design`` and ``extra`` ones."""
        design = np.asarray(design, dtype=float)
        size = design.shape[0]
        entries = [(k, k) for k in range(1, size - 1)]
        for i in range(size):
            for j in range(i + 1, size):
                if design[i, j] != 0.0 or (i, j) in (extra or ()):
                    entries.append((i, j))
        for i, j in extra or ():
            i, j = min(i, j), max(i, j)
            if not (0 <= i < j < size):
                raise ExtractionError(f"extra coupling ({i}, {j}) lies outside a {size} x {size} matrix "
                                      f"(rows 0 = S, 1..{size - 2}, {size - 1} = L)")
            if (i, j) not in entries:
                entries.append((i, j))
        return cls(size, tuple(entries))

    @property
    def order(self) -> int:
        return self.size - 2

    def index(self, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        rows = torch.tensor([i for i, _ in self.entries], device=device)
        cols = torch.tensor([j for _, j in self.entries], device=device)
        return rows, cols

    def values(self, matrix: torch.Tensor) -> torch.Tensor:
        """``(..., E)`` the topology's entries of ``(..., N+2, N+2)`` matrices."""
        rows, cols = self.index(matrix.device)
        return matrix[..., rows, cols]

    def matrix(self, values: torch.Tensor) -> torch.Tensor:
        """``(n, N+2, N+2)`` symmetric matrices from ``(n, E)`` entry values."""
        rows, cols = self.index(values.device)
        out = values.new_zeros(values.shape[0], self.size, self.size)
        out[:, rows, cols] = values
        out[:, cols, rows] = values
        return out

    def names(self) -> list[str]:
        """``M11``, ``MS1``, ``M2-11``: rows named S, 1..N, L."""
        label = lambda k: "S" if k == 0 else ("L" if k == self.size - 1 else str(k))  # noqa: E731
        sep = lambda i, j: "-" if self.size - 2 >= 10 and i not in (0, self.size - 1) and j not in (0, self.size - 1) else ""  # noqa: E731
        return [f"M{label(i)}{sep(i, j)}{label(j)}" for i, j in self.entries]


@dataclass
class NoiseModel:
    """Trace noise of the VNA: the residual is read in its units.

    Attributes:
        magnitude_db: standard deviation of |S| in dB.
        phase_deg: standard deviation of the phase in degrees.
        floor_db: absolute noise floor, dB (the trace noise of a null).
        model_error: what the model may leave unexplained, linear ``|dS|`` per point (0 for a model of
            the simulator's own sweeps; a few 1e-3 for an EM-simulated or real filter, whose physics no
            coupling matrix follows exactly). It adds to the floor, so on noiseless EM data the
            residual reads in units of this tolerance: the verdict is then one of model adequacy.
    """

    magnitude_db: float = 0.05
    phase_deg: float = 0.5
    floor_db: float = -70.0
    model_error: float = 0.0

    @property
    def relative(self) -> float:
        """Standard deviation of each real component of ``S / |S|``."""
        m = self.magnitude_db * math.log(10.0) / 20.0
        p = math.radians(self.phase_deg)
        return math.sqrt(0.5 * (m * m + p * p))

    @property
    def floor(self) -> float:
        return 10.0 ** (self.floor_db / 20.0)

    def weight(self, data: torch.Tensor) -> "_Weight":
        """The weight that reads a residual against ``data`` in units of this noise: its component along
        ``data`` (magnitude) over ``magnitude_db``'s share of ``|S|``, the one across it (phase) over
        ``phase_deg``'s, each plus the floor."""
        magnitude = self.magnitude_db * math.log(10.0) / 20.0
        phase = math.radians(self.phase_deg)
        size = data.abs()
        rotation = torch.where(size > 0, data.conj() / size.clamp_min(1e-300), torch.ones_like(data))
        floor = self.floor + self.model_error
        return _Weight(rotation, 1.0 / (magnitude * size + floor), 1.0 / (phase * size + floor))


@dataclass
class _Weight:
    """A real-linear weight on complex residuals: ``z -> w_r Re(u z) + j w_t Im(u z)``, all ``(n, C, P)``.

    With ``u = conj(S)/|S|`` the real part is the residual along ``S`` (its magnitude error) and the
    imaginary part the one across it (its phase error), each weighed by its own noise.
    """

    rotation: torch.Tensor
    radial: torch.Tensor
    tangential: torch.Tensor

    @classmethod
    def uniform(cls, data: torch.Tensor) -> "_Weight":
        ones = torch.ones(data.shape, dtype=data.real.dtype, device=data.device)
        return cls(torch.ones_like(data), ones, ones)

    def rows(self, index: torch.Tensor) -> "_Weight":
        """The weight of the sweeps ``index``."""
        return _Weight(self.rotation[index], self.radial[index], self.tangential[index])

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        """``z`` ``(n, C, P)`` or ``(n, C, P, q)`` (a Jacobian: each column weighed alike)."""
        extra = z.dim() - self.rotation.dim()
        pad = lambda t: t.reshape(t.shape + (1,) * extra)  # noqa: E731
        rotated = pad(self.rotation) * z
        return torch.complex(pad(self.radial) * rotated.real, pad(self.tangential) * rotated.imag)


@dataclass
class Extraction:
    """What the fit found, one row per sweep.

    Attributes:
        matrix: ``(n, N+2, N+2)`` extracted coupling matrices.
        loss: ``(n, N)`` resonator loss ``g_k = 1/(FBW Qu_k)`` (equal entries when one Q is fitted).
        phase: ``(n, 4)`` ``a1, b1, a2, b2``, rad (see the module docstring).
        residual: ``(n,)`` rms complex residual in units of the trace noise.
        residual_abs: ``(n,)`` rms complex residual |S_meas - S_model| (linear).
        fit_error_db: ``(n,)`` rms of the dB difference of |S11| and |S21|, model against measurement.
        worst_error_db: ``(n,)`` the largest such dB difference (points above the noise floor).
        reliable: ``(n,)`` bool, the residual is within ``reliable_residual`` noise units.
        iterations: LM iterations run.
        fractional_bandwidth: ``BW / f0`` of the plan the fit used.
        dispersion: ``(n, 2)`` slopes ``d`` of the inter-resonator and the port couplings across the band
            (``M_ij (1 + d x)``), or None when the fit had no dispersion.
        cutoff_mhz: the waveguide cutoff of the frequency mapping, or None (lumped mapping).
    """

    matrix: torch.Tensor
    loss: torch.Tensor
    phase: torch.Tensor
    residual: torch.Tensor
    residual_abs: torch.Tensor
    fit_error_db: torch.Tensor
    worst_error_db: torch.Tensor
    reliable: torch.Tensor
    iterations: int
    fractional_bandwidth: float
    extra: dict = field(default_factory=dict)
    dispersion: torch.Tensor | None = None
    cutoff_mhz: float | None = None

    @property
    def q_unloaded(self) -> torch.Tensor:
        """``(n, N)`` unloaded Q of each resonator (inf where the fitted loss is 0)."""
        return 1.0 / (self.fractional_bandwidth * self.loss.clamp_min(0.0))


def port_columns(matrix: torch.Tensor, lam: torch.Tensor, loss: torch.Tensor) -> torch.Tensor:
    """``(n, P, N+2, 2)`` the S and L columns of ``A(lam)^-1``, ``A = lam W - jR + M - jG``.

    Args:
        matrix: ``(n, N+2, N+2)`` real, or ``(n, P, N+2, N+2)`` one per point (dispersive couplings).
        lam: ``(P,)`` normalised frequencies.
        loss: ``(n, N)`` resonator loss.
    """
    n, size = matrix.shape[0], matrix.shape[-1]
    complex_dtype = torch.complex128 if matrix.dtype == torch.float64 else torch.complex64
    w = torch.ones(size, dtype=matrix.dtype, device=matrix.device)
    w[0] = w[-1] = 0.0
    diagonal_imag = torch.zeros(n, size, dtype=matrix.dtype, device=matrix.device)
    diagonal_imag[:, 0] = diagonal_imag[:, -1] = -1.0
    diagonal_imag[:, 1:-1] = -loss
    a = (matrix if matrix.dim() == 4 else matrix[:, None]).to(complex_dtype) + torch.diag_embed(
        torch.complex(lam[None, :, None] * w, diagonal_imag[:, None, :].expand(-1, lam.shape[0], -1))
    )
    rhs = torch.zeros(size, 2, dtype=complex_dtype, device=matrix.device)
    rhs[0, 0] = rhs[-1, 1] = 1.0
    return torch.linalg.solve(a, rhs.expand(n, lam.shape[0], size, 2))


def measured_response(result: "Extraction", frequencies_mhz: torch.Tensor, passband_mhz: tuple[float, float]):
    """``(S11, S21, S22)`` ``(n, P)`` of the extracted models at the measurement plane (phase loading on)."""
    f = torch.as_tensor(frequencies_mhz, dtype=torch.float64).reshape(-1)
    topology = Topology(result.matrix.shape[-1], tuple((i, j) for i in range(result.matrix.shape[-1])
                                                        for j in range(i, result.matrix.shape[-1])))
    lam, x = frequency_mapping(f, passband_mhz, result.cutoff_mhz)
    model = _Model(topology, lam, x, True, 3, dispersion=result.dispersion is not None)
    parts = [topology.values(result.matrix.double()), result.loss.double()]
    if result.dispersion is not None:
        parts.append(result.dispersion.double())
    p = torch.cat(parts + [result.phase.double()], dim=1)
    curves, _ = model(p, False)
    return curves[:, 0], curves[:, 1], curves[:, 2]


def frequency_mapping(frequencies_mhz: torch.Tensor, passband_mhz: tuple[float, float],
                      cutoff_mhz: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(lam, x)`` ``(P,)``: the low-pass frequency of each point and ``x = (f - f0) / BW``.

    Lumped: ``lam = (f0/BW)(f/f0 - f0/f)``, ``f0 = sqrt(f1 f2)``. Waveguide (``cutoff_mhz``): the same
    in ``u = sqrt(f^2 - fc^2)`` (proportional to ``1 / lambda_g``), so ``lam`` follows the guide
    wavelength of the cavities.

    Raises:
        ExtractionError: a cutoff at or above the sweep's lowest frequency.
    """
    f = torch.as_tensor(frequencies_mhz, dtype=torch.float64).reshape(-1)
    f1, f2 = float(passband_mhz[0]), float(passband_mhz[1])
    f0, bw = math.sqrt(f1 * f2), f2 - f1
    x = (f - f0) / bw
    if cutoff_mhz is None:
        return (f0 / bw) * (f / f0 - f0 / f), x
    if not 0 < cutoff_mhz < float(f.min()):
        raise ExtractionError(f"cutoff_mhz {cutoff_mhz}: a waveguide cutoff must lie between 0 and the sweep's lowest "
                              f"frequency ({float(f.min()):.1f} MHz)")
    u = lambda v: torch.sqrt(torch.as_tensor(v, dtype=torch.float64) ** 2 - cutoff_mhz**2)  # noqa: E731
    u1, u2 = u(f1), u(f2)
    u0, bu = torch.sqrt(u1 * u2), u2 - u1
    return (u0 / bu) * (u(f) / u0 - u0 / u(f)), x


def cramer_rao_bound(
    frequencies_mhz: torch.Tensor,
    matrix: torch.Tensor,
    *,
    passband_mhz: tuple[float, float],
    loss: torch.Tensor | float = 0.0,
    phase: torch.Tensor | None = None,
    topology: Topology | None = None,
    noise: NoiseModel | None = None,
    per_resonator_q: bool = False,
    held_phase: bool = False,
    known: tuple[str, ...] = (),
) -> torch.Tensor:
    """``(n, E)`` the smallest standard deviation any unbiased fit of the topology's entries can have.

    The Cramer-Rao bound of a 3-port-curve (S11, S21, S22) sweep of these filters under ``noise``:
    the inverse Fisher information of the fit's unknowns (entries, loss, phase loading unless
    ``held_phase``) at the true values. It says what the noise allows: ``extract`` on simulated
    sweeps should reach it, and no method can beat it without knowing more than the sweep.

    Args:
        frequencies_mhz: ``(P,)`` sweep frequencies, MHz.
        matrix: ``(n, N+2, N+2)`` the true matrices.
        passband_mhz: ``(f1, f2)`` of the design, MHz.
        loss: resonator loss ``g = 1/(FBW Qu)``: a number or ``(n, N)``.
        phase: ``(n, 4)`` true phase loading ``a1, b1, a2, b2`` (default zero).
        topology: the fitted entries (default: every non-zero entry of ``matrix[0]`` and the diagonal).
        noise: the trace noise (default ``NoiseModel()``).
        per_resonator_q: the fit has one loss per resonator.
        held_phase: the phase loading is known (one fixture's, shared by many sweeps).
        known: further unknowns taken as known, to see what trades off with what: ``"delays"``
            (``b1, b2``), ``"offsets"`` (``a1, a2``), ``"loss"``.
    """
    noise = noise or NoiseModel()
    matrix = torch.as_tensor(matrix, dtype=torch.float64)
    n, size = matrix.shape[0], matrix.shape[-1]
    topology = topology or Topology.of_design(matrix[0].cpu().numpy())
    f = torch.as_tensor(frequencies_mhz, dtype=torch.float64, device=matrix.device).reshape(-1)
    f0, bw = math.sqrt(passband_mhz[0] * passband_mhz[1]), passband_mhz[1] - passband_mhz[0]
    model = _Model(topology, (f0 / bw) * (f / f0 - f0 / f), (f - f0) / bw, per_resonator_q, 3)
    loss = torch.as_tensor(loss, dtype=torch.float64, device=matrix.device).expand(n, size - 2)
    loss = loss if per_resonator_q else loss.mean(dim=1, keepdim=True)
    phase = torch.zeros(n, 4) if phase is None else torch.as_tensor(phase)
    phase = phase.to(dtype=torch.float64, device=matrix.device).expand(n, 4)
    p = torch.cat((topology.values(matrix), loss, phase), dim=1)
    curves, jac = model(p, True)
    unknown_names = {"delays", "offsets", "loss"}
    if not set(known) <= unknown_names:
        raise ExtractionError(f"known = {tuple(known)}: each must be one of {sorted(unknown_names)}")
    e, q = len(topology.entries), p.shape[1]
    drop = set(range(q - 4, q)) if held_phase else set()
    drop |= {q - 3, q - 1} if "delays" in known else set()
    drop |= {q - 4, q - 2} if "offsets" in known else set()
    drop |= set(range(e, q - 4)) if "loss" in known else set()
    jac = jac[..., [k for k in range(q) if k not in drop]]
    jw = noise.weight(curves)(jac).reshape(n, -1, jac.shape[-1])
    info = (jw.conj().transpose(1, 2) @ jw).real
    variance = torch.diagonal(torch.linalg.inv(info), dim1=1, dim2=2)[:, : len(topology.entries)]
    return variance.clamp_min(0.0).sqrt()


class _Model:
    """Measured S-parameters of the parameter vector ``[entries, loss, phase]`` and their Jacobian."""

    def __init__(self, topology: Topology, lam: torch.Tensor, x: torch.Tensor, per_resonator_q: bool, ports: int,
                 dispersion: bool = False):
        self.topology = topology
        self.lam, self.x = lam, x
        self.ports = ports  # 1: S11 only; 2: S11, S21; 3: S11, S21, S22
        self.num_entries = len(topology.entries)
        self.num_loss = topology.order if per_resonator_q else 1
        self.num_dispersion = 2 if dispersion else 0
        self.rows, self.cols = topology.index(lam.device)
        last = topology.size - 1
        port = [(i == 0 or j == last) and i != j for i, j in topology.entries]
        inner = [(i != j) and not q for (i, j), q in zip(topology.entries, port)]
        # (2, E): which dispersion slope each entry follows (inter-resonator, port); self couplings none
        self.groups = torch.tensor([inner, port], dtype=lam.dtype, device=lam.device)
        self.bound = math.inf

    def valid(self, p: torch.Tensor) -> torch.Tensor:
        """``(n,)`` parameters a physical filter can have: couplings within ``bound``, loss >= 0."""
        e = self.num_entries
        return (p[:, :e].abs().amax(dim=1) <= self.bound) & (p[:, e : e + self.num_loss].amin(dim=1) >= 0.0)

    @property
    def num_params(self) -> int:
        return self.num_entries + self.num_loss + self.num_dispersion + 4

    def split(self, p: torch.Tensor):
        """``(matrix, loss, phase)`` of ``p`` (``dispersion(p)`` gives the slopes)."""
        e, nl = self.num_entries, self.num_loss
        loss = p[:, e : e + nl].expand(-1, self.topology.order) if nl == 1 else p[:, e : e + nl]
        return self.topology.matrix(p[:, :e]), loss, p[:, -4:]

    def dispersion(self, p: torch.Tensor) -> torch.Tensor | None:
        """``(n, 2)`` the slopes (inter-resonator, port couplings), or None without dispersion."""
        if not self.num_dispersion:
            return None
        start = self.num_entries + self.num_loss
        return p[:, start : start + self.num_dispersion]

    def __call__(self, p: torch.Tensor, jacobian: bool):
        """``(n, C, P)`` complex measured curves (C = S11, S21, S22 as ``ports`` asks) and
        ``(n, C, P, q)`` their derivatives (or None)."""
        matrix, loss, phase = self.split(p)
        slopes = self.dispersion(p)
        if slopes is not None:  # M_ij(x) = M_ij (1 + d_group x): one matrix per point
            d_entry = slopes @ self.groups  # (n, E)
            varying = self.topology.matrix(p[:, : self.num_entries] * d_entry)  # (n, K, K): M_ij d_ij
            per_point = matrix[:, None] + self.x[None, :, None, None] * varying[:, None]
            x_cols = port_columns(per_point, self.lam, loss.clamp_min(0.0))
        else:
            x_cols = port_columns(matrix, self.lam, loss.clamp_min(0.0))  # (n, P, K, 2)
        xs, xl = x_cols[..., 0], x_cols[..., 1]  # (n, P, K): A^-1[:, S], A^-1[:, L]
        s11 = 1.0 + 2j * xs[..., 0]
        s21 = -2j * xl[..., 0]
        s22 = 1.0 + 2j * xl[..., -1]
        a1, b1, a2, b2 = (phase[:, k, None] for k in range(4))
        x = self.x[None, :]
        e11 = torch.exp(-1j * (a1 + b1 * x))
        e22 = torch.exp(-1j * (a2 + b2 * x))
        e21 = torch.exp(-0.5j * ((a1 + a2) + (b1 + b2) * x))
        curves = [s11 * e11, s21 * e21, s22 * e22][: self.ports]
        out = torch.stack(curves, dim=1)
        if not jacobian:
            return out, None
        i, j = self.rows, self.cols
        diag = (i == j).to(xs.dtype)
        # d A^-1_ab / dM_ij = -(A^-1_ai A^-1_jb + A^-1_aj A^-1_ib) (i != j), -A^-1_ai A^-1_ib (i == j)
        scale = 1.0 - 0.5 * diag
        d_ss = -2.0 * scale * xs[..., i] * xs[..., j]
        d_ls = -scale * (xl[..., i] * xs[..., j] + xl[..., j] * xs[..., i])
        d_ll = -2.0 * scale * xl[..., i] * xl[..., j]
        # d A^-1_ab / dg_k = j A^-1_ak A^-1_bk
        g_ss = 1j * xs[..., 1:-1] ** 2
        g_ls = 1j * xl[..., 1:-1] * xs[..., 1:-1]
        g_ll = 1j * xl[..., 1:-1] ** 2
        if self.num_loss == 1:
            g_ss, g_ls, g_ll = (t.sum(dim=-1, keepdim=True) for t in (g_ss, g_ls, g_ll))
        x3 = self.x[None, :, None]
        if slopes is not None:
            # dS/dM_e = dS/dM_e(x) (1 + d_e x); dS/dd_g = sum over the group's entries of dS/dM_e(x) M_e x
            along = 1.0 + x3 * d_entry[:, None, :]  # (n, P, E)
            chain = (p[:, None, : self.num_entries] * x3)[..., None] * self.groups.T[None, None]  # (n, P, E, 2)
            slope_terms = lambda d: (d[..., None] * chain).sum(dim=2)  # noqa: E731
            s_ss, s_ls, s_ll = slope_terms(d_ss), slope_terms(d_ls), slope_terms(d_ll)
            d_ss, d_ls, d_ll = d_ss * along, d_ls * along, d_ll * along
            g_ss, g_ls, g_ll = (torch.cat((g, s), dim=-1) for g, s in ((g_ss, s_ss), (g_ls, s_ls), (g_ll, s_ll)))

        def phase_terms(curve, w1, w2):
            c = curve[..., None]
            return torch.cat((-1j * w1 * c, -1j * w1 * x3 * c, -1j * w2 * c, -1j * w2 * x3 * c), dim=-1)

        j11 = torch.cat((2j * d_ss, 2j * g_ss), dim=-1) * e11[..., None]
        j11 = torch.cat((j11, phase_terms(curves[0], 1.0, 0.0)), dim=-1)
        parts = [j11]
        if self.ports >= 2:
            j21 = torch.cat((-2j * d_ls, -2j * g_ls), dim=-1) * e21[..., None]
            parts.append(torch.cat((j21, phase_terms(curves[1], 0.5, 0.5)), dim=-1))
        if self.ports >= 3:
            j22 = torch.cat((2j * d_ll, 2j * g_ll), dim=-1) * e22[..., None]
            parts.append(torch.cat((j22, phase_terms(curves[2], 0.0, 1.0)), dim=-1))
        return out, torch.stack(parts, dim=1)


def _levenberg_marquardt(model: _Model, p: torch.Tensor, data: torch.Tensor, weight: _Weight,
                         iterations: int, good_enough: float, tolerance: float = 1e-7):
    """Batched LM on ``sum |weight(S(p) - data)|^2``; ``p`` ``(n, q)``, ``data`` ``(n, C, P)``.

    A row stops when its rms weighted residual is below ``good_enough``, when an accepted step gains
    less than ``tolerance`` of the cost, or when its steps shrink to nothing.
    """
    n, q = p.shape
    damping = torch.full((n,), 1e-3, dtype=p.dtype, device=p.device)
    curves, jac = model(p, True)
    r = weight(curves - data)
    cost = (r.abs() ** 2).sum(dim=(1, 2))
    eye = torch.eye(q, dtype=p.dtype, device=p.device)
    floor = good_enough**2 * data[0].numel()
    done = cost < floor
    used = 0
    for used in range(1, iterations + 1):
        # only the rows still running are evaluated (a few slow rows then cost what they need)
        rows = (~done).nonzero().flatten()
        if rows.numel() == 0:
            break
        w, pa, ra, ca, da = weight.rows(rows), p[rows], r[rows], cost[rows], damping[rows]
        jw = w(jac[rows]).reshape(rows.numel(), -1, q)
        jtj = (jw.conj().transpose(1, 2) @ jw).real
        jtr = (jw.conj().transpose(1, 2) @ ra.reshape(rows.numel(), -1, 1)).real[..., 0]
        diag = torch.diagonal(jtj, dim1=1, dim2=2).clamp_min(1e-12)
        system = jtj + da[:, None, None] * torch.diag_embed(diag) + 1e-15 * eye
        step = -torch.linalg.solve(system, jtr)
        trial = pa + step
        trial_curves, trial_jac = model(trial, True)
        trial_r = w(trial_curves - data[rows])
        trial_cost = (trial_r.abs() ** 2).sum(dim=(1, 2))
        better = (trial_cost < ca) & torch.isfinite(trial_cost) & model.valid(trial)
        gain = (ca - trial_cost) / ca.clamp_min(1e-300)
        pa = torch.where(better[:, None], trial, pa)
        ca = torch.where(better, trial_cost, ca)
        p = p.index_copy(0, rows, pa)
        r = r.index_copy(0, rows, torch.where(better[:, None, None], trial_r, ra))
        jac = jac.index_copy(0, rows, torch.where(better[:, None, None, None], trial_jac, jac[rows]))
        cost = cost.index_copy(0, rows, ca)
        tiny = step.abs().amax(dim=1) <= 1e-10 * (1.0 + pa.abs().amax(dim=1))
        stop = (better & (gain < tolerance)) | (da > 1e12) | (ca < floor) | tiny
        done = done.index_copy(0, rows, stop)
        damping = damping.index_copy(0, rows, torch.where(better, (da / 3.0).clamp_min(1e-9), da * 4.0))
    return p, cost, used


def extract(
    frequencies_mhz: torch.Tensor,
    s11: torch.Tensor,
    s21: torch.Tensor | None,
    s22: torch.Tensor | None,
    *,
    passband_mhz: tuple[float, float],
    design: np.ndarray | torch.Tensor,
    q_unloaded: float = math.inf,
    topology: Topology | None = None,
    start: torch.Tensor | None = None,
    start_phase: torch.Tensor | None = None,
    start_loss: torch.Tensor | None = None,
    per_resonator_q: bool = False,
    fit_phase: bool = True,
    noise: NoiseModel | None = None,
    restarts: int = 12,
    start_spread: float = 0.3,
    iterations: int = 60,
    reliable_residual: float = 3.0,
    shared_phase: bool = False,
    seed: int = 0,
    dispersion: bool = False,
    cutoff_mhz: float | None = None,
    fit_window_mhz: tuple[float, float] | None = None,
    start_dispersion: torch.Tensor | None = None,
) -> Extraction:
    """Fit the coupling matrix, resonator loss and port phase loading to measured sweeps.

    Args:
        frequencies_mhz: ``(P,)`` sweep frequencies, MHz.
        s11: ``(n, P)`` complex measured S11.
        s21: ``(n, P)`` complex S21, or None: a reflection-only fit (S11 alone fixes a lossless filter's
            response, but not always one matrix: the transmission zeros' side of the axis and the
            loss split between resonators are not seen; the port-2 phase loading is not fitted).
        s22: ``(n, P)`` complex S22, or None (S11 and S21 only).
        passband_mhz: ``(f1, f2)`` of the design, MHz: fixes the normalised frequency.
        design: ``(N+2, N+2)`` design matrix: the start and the topology.
        q_unloaded: starting unloaded Q (inf: start lossless).
        topology: the unknown entries (default: ``Topology.of_design(design)``).
        start: ``(n, N+2, N+2)`` starting matrices instead of the design (a tuner's prediction).
        start_phase: ``(n, 4)`` starting phase loading ``a1, b1, a2, b2`` instead of zero.
        start_loss: ``(n, N)`` starting resonator loss instead of the one ``q_unloaded`` gives.
        per_resonator_q: fit one Q per resonator instead of one for all.
        fit_phase: fit the port phase loading (off for sweeps known to be de-embedded).
        noise: the trace noise the residual is measured against.
        restarts: a sweep whose fit from the start is not reliable is fitted again from this many
            starts that detune the resonators by ``start_spread`` times a standard normal; the best
            fit is kept (0: no second try).
        start_spread: standard deviation of the extra starts' detunings, normalised frequency.
        iterations: LM iterations per stage.
        reliable_residual: a fit whose rms residual exceeds this many noise units is not reliable.
        shared_phase: the sweeps were measured through one fixture (same cables and reference planes),
            so they share one port phase loading: it is estimated from every reliable fit together
            (each sweep's estimate weighed by its information, the joint fit to first order) and each
            sweep is fitted again with it held. On a narrow sweep the delays trade off with the end
            resonators' self couplings, so this is what brings those to the noise of a known fixture.
            A sweep the shared loading does not explain keeps its own fit.
        seed: seed of the extra starts.
        dispersion: fit the couplings' slopes across the band (``M_ij (1 + d x)``, one slope for the
            inter-resonator couplings, one for the port couplings).
        cutoff_mhz: map frequency through the guide wavelength of a waveguide with this cutoff, MHz.
        fit_window_mhz: ``(low, high)``: fit, and judge, only the points in it (where the narrowband
            model is meant to hold); the summary's errors are over the window.
        start_dispersion: ``(n, 2)`` starting slopes (default 0).

    Returns:
        ``Extraction`` with one row per sweep.
    """
    noise = noise or NoiseModel()
    dtype = torch.float64
    device = s11.device
    f = torch.as_tensor(frequencies_mhz, dtype=dtype, device=device).reshape(-1)
    f1, f2 = float(passband_mhz[0]), float(passband_mhz[1])
    f0, bw = math.sqrt(f1 * f2), f2 - f1
    if s21 is None and s22 is not None:
        raise ExtractionError("S22 without S21: give S21 too, or fit S11 alone")
    keep = _window(f, fit_window_mhz)
    if keep is not None:
        f = f[keep]
    lam, x = frequency_mapping(f, (f1, f2), cutoff_mhz)
    lam, x = lam.to(device), x.to(device)
    design_t = torch.as_tensor(np.asarray(design, dtype=float), dtype=dtype, device=device)
    topology = topology or Topology.of_design(design_t.cpu().numpy())
    if design_t.shape != (topology.size, topology.size):
        raise ExtractionError(f"design matrix {tuple(design_t.shape)} does not fit a topology of size {topology.size}")
    curves = [c for c in (s11, s21, s22) if c is not None]
    data = torch.stack([torch.as_tensor(c, device=device).to(torch.complex128) for c in curves], dim=1)  # (n, C, P)
    if keep is not None:
        data = data[..., keep]
    n = data.shape[0]
    model = _Model(topology, lam, x, per_resonator_q, data.shape[1], dispersion=dispersion)
    # a fit that wanders off to couplings many times the design's has lost the filter
    model.bound = 4.0 * float(design_t.abs().max()) + 1.0
    fbw = bw / f0
    base = design_t.expand(n, -1, -1) if start is None else torch.as_tensor(start, dtype=dtype, device=device)
    p0 = _start_parameters(model, base, 0.0 if math.isinf(q_unloaded) else 1.0 / (fbw * q_unloaded),
                           start_phase, start_loss, start_dispersion if dispersion else None)
    mask = torch.ones(model.num_params, dtype=dtype, device=device)
    if not fit_phase:
        mask[-4:] = 0.0
    if data.shape[1] == 1:  # S11 alone does not see port 2
        mask[-2:] = 0.0
    masked = _Masked(model, mask)
    # stage one holds the phase loading and the dispersion at their starts: the skirts' phase estimate is
    # poor on a narrow sweep of a detuned unit, so the first fit starts at zero phase loading and the
    # estimate seeds the restarts
    e0 = len(topology.entries)
    held = mask.clone()
    held[-4:] = 0.0
    held[e0 + model.num_loss : e0 + model.num_loss + model.num_dispersion] = 0.0
    frozen = _Masked(model, held)

    def summary(p: torch.Tensor, used: int) -> Extraction:
        matrix, loss, phase = model.split(p)
        fitted, _ = model(p, False)
        return _summary(matrix, loss.clamp_min(0.0), phase, fitted, data, noise, reliable_residual, used, fbw)

    p, cost, used = _fit(frozen, masked, p0, data, noise, iterations)
    result = summary(p, used)
    shared = None
    if shared_phase and fit_phase and n > 1 and int(result.reliable.sum()) >= 2:
        # the fixture's loading from the sweeps that fitted, then every sweep again with it held; the
        # restarts of the sweeps still missing start from it too
        p, shared = _share_phase(frozen, p, p0, data, noise, iterations, result.reliable, reliable_residual)
        p0 = p0.clone()
        p0[:, -4:] = shared
        result = summary(p, used)
        cost = 2.0 * result.residual**2 * data[0].numel()
    retry = (~result.reliable).nonzero().flatten()
    if restarts > 0 and retry.numel() > 0:
        generator = torch.Generator(device="cpu").manual_seed(int(seed))
        rep = p0[retry, None].repeat(1, restarts, 1)
        kick = start_spread * torch.randn(retry.numel(), restarts, topology.order, generator=generator, dtype=dtype)
        kick[:, 0] = 0.0
        rep[:, :, : topology.order] += kick.to(device)
        if fit_phase and shared is None:
            rep[:, ::2, -4:] = _initial_phase(model, p0[retry], data[retry], x)[:, None]
        p, used_again = _best_restart(frozen, masked, p, cost, retry, rep, data, noise, iterations)
        result = summary(p, used + used_again)
        result.extra["restarted"] = int(retry.numel())
    if shared is not None:
        result.extra["shared_phase"] = shared
    result.matrix, result.phase = design_gauge(result.matrix, result.phase, design)
    result.dispersion = model.dispersion(p)
    result.cutoff_mhz = cutoff_mhz
    if fit_window_mhz is not None:
        result.extra["fit_window_mhz"] = (float(fit_window_mhz[0]), float(fit_window_mhz[1]))
    return result


def keep_better(result: Extraction, rows: torch.Tensor, other: Extraction) -> tuple[Extraction, torch.Tensor]:
    """``result`` with its ``rows`` replaced by ``other``'s fits (of those rows' sweeps, from another start)
    where those have the smaller residual; and ``(k,)`` bool, which of ``rows`` took ``other``'s."""
    took = torch.nan_to_num(other.residual, nan=math.inf) < torch.nan_to_num(result.residual[rows], nan=math.inf)
    names = ["matrix", "loss", "phase", "residual", "residual_abs", "fit_error_db", "worst_error_db", "reliable"]
    if result.dispersion is not None:
        names.append("dispersion")
    merged = {}
    for name in names:
        mine, theirs = getattr(result, name).clone(), getattr(other, name)
        mine[rows[took]] = theirs[took]
        merged[name] = mine
    return Extraction(**merged, iterations=max(result.iterations, other.iterations),
                      fractional_bandwidth=result.fractional_bandwidth, extra=dict(result.extra),
                      cutoff_mhz=result.cutoff_mhz), took


def design_gauge(matrix: torch.Tensor, phase: torch.Tensor,
                 design: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(matrix, phase)`` with the signs of the design: the same S-parameters, comparable entry by entry.

    A sweep does not fix the sign of a resonator's row: ``D M D`` with ``D = diag(1, +-1, ..., +-1)`` has
    the same S11 and S22, and the same S21 up to the load's sign, which ``a2 += 2 pi`` undoes (``a1 + a2``
    modulo 4 pi carries the sign of S21). A fit can land on any of them (on a combline chebyshev-6 at its
    z* one in two fits came back with ``M_34`` negative), and a tuner that compares it with the design
    would then drive that coupling through zero. Over the design's strongest couplings (a maximum
    spanning tree from the source), each node takes the sign that gives its tree coupling the
    design's sign; the weaker couplings off the tree (cross couplings) keep the sign the sweep gives
    them relative to it, which is physical, and a weak coupling's noisy sign never flips a strong one.

    Args:
        matrix: ``(n, K, K)`` extracted matrices.
        phase: ``(n, 4)`` their phase loading ``a1, b1, a2, b2``, rad.
        design: ``(K, K)`` the design (on the host or the device).
    """
    design = np.asarray(design.detach().cpu() if isinstance(design, torch.Tensor) else design, dtype=float)
    size = design.shape[-1]
    strength = np.abs(design) * (1.0 - np.eye(size))  # the tree is the design's, read on the host once
    tree, seen = [], {0}
    while True:  # Prim: the strongest design coupling from the tree to a node not yet on it
        reach = [(strength[i, j], i, j) for i in seen for j in range(size) if j not in seen and strength[i, j] > 0]
        if not reach:
            break
        _, i, j = max(reach)
        seen.add(j)
        tree.append((i, j))
    signs = torch.ones(matrix.shape[0], size, dtype=matrix.dtype, device=matrix.device)
    for i, j in tree:
        agrees = torch.sign(matrix[:, i, j]) * float(np.sign(design[i, j])) >= 0
        signs[:, j] = torch.where(agrees, signs[:, i], -signs[:, i])
    matrix = signs[:, :, None] * matrix * signs[:, None, :]
    phase = phase.clone()
    phase[:, 2] = torch.where(signs[:, -1] < 0, phase[:, 2] + 2.0 * math.pi, phase[:, 2])
    return matrix, phase


def _window(f: torch.Tensor, fit_window_mhz: tuple[float, float] | None) -> torch.Tensor | None:
    """``(P,)`` bool of the points inside the fit window (None: every point)."""
    if fit_window_mhz is None:
        return None
    low, high = float(fit_window_mhz[0]), float(fit_window_mhz[1])
    keep = (f >= low) & (f <= high)
    if int(keep.sum()) < 8:
        raise ExtractionError(f"fit window {low:g}-{high:g} MHz holds {int(keep.sum())} of the sweep's points "
                              f"({float(f[0]):g}-{float(f[-1]):g} MHz); it needs at least 8")
    return keep


def _start_parameters(model: "_Model", base: torch.Tensor, g0: float, start_phase, start_loss,
                      start_dispersion) -> torch.Tensor:
    """``(n, num_params)`` starts: ``base``'s entries, loss ``g0`` (or ``start_loss``), zero dispersion and phase
    loading (or the given starts)."""
    n, dtype, device = base.shape[0], base.dtype, base.device
    e0 = len(model.topology.entries)
    p0 = torch.cat(
        (model.topology.values(base), torch.full((n, model.num_loss), g0, dtype=dtype, device=device),
         torch.zeros(n, model.num_dispersion + 4, dtype=dtype, device=device)), dim=1)
    if start_dispersion is not None:
        p0[:, e0 + model.num_loss : e0 + model.num_loss + 2] = torch.as_tensor(start_dispersion, dtype=dtype, device=device)
    if start_phase is not None:
        p0[:, -4:] = torch.as_tensor(start_phase, dtype=dtype, device=device)
    if start_loss is not None:
        loss0 = torch.as_tensor(start_loss, dtype=dtype, device=device)
        p0[:, e0 : e0 + model.num_loss] = loss0 if model.num_loss > 1 else loss0.mean(dim=1, keepdim=True)
    return p0


def _best_restart(frozen: "_Masked", masked: "_Masked", p: torch.Tensor, cost: torch.Tensor, retry: torch.Tensor,
                  rep: torch.Tensor, data: torch.Tensor, noise: NoiseModel, iterations: int) -> tuple[torch.Tensor, int]:
    """The ``retry`` rows of ``p`` fitted again from each of their ``rep`` ``(k, restarts, params)`` starts; a row
    takes its best restart where that beats its ``cost``. Returns the parameters and the iterations used."""
    k, restarts = rep.shape[:2]
    p_rep, cost_rep, used = _fit(frozen, masked, rep.reshape(k * restarts, -1),
                                 data[retry].repeat_interleave(restarts, dim=0), noise, iterations)
    cost_rep = cost_rep.reshape(k, restarts)
    best = cost_rep.argmin(dim=1)
    p_best = p_rep.reshape(k, restarts, -1)[torch.arange(k, device=p.device), best]
    improved = cost_rep.min(dim=1).values < cost[retry]
    return p.index_copy(0, retry, torch.where(improved[:, None], p_best, p[retry])), used


def _share_phase(frozen: "_Masked", p: torch.Tensor, p0: torch.Tensor, data: torch.Tensor, noise: NoiseModel,
                 iterations: int, use: torch.Tensor, reliable_residual: float):
    """One phase loading for every sweep: the information-weighted mean of the ``use`` rows' estimates,
    then every sweep fitted again with it held (the ``use`` rows from their fit, the others from their
    start ``p0``). Returns the new ``p`` (a row the shared loading does not explain keeps its own) and
    the ``(4,)`` shared loading."""
    model = frozen.model
    _, jac = model(p, True)
    q = p.shape[1]
    jw = noise.weight(data)(jac).reshape(p.shape[0], -1, q)
    info = (jw.conj().transpose(1, 2) @ jw).real
    ridge = 1e-12 * torch.diag_embed(torch.diagonal(info, dim1=1, dim2=2).clamp_min(1e-12))
    covariance = torch.linalg.inv(info + ridge)
    # the information each sweep has about the phase loading once its own couplings and loss are free
    phase_info = torch.linalg.inv(covariance[:, -4:, -4:])[use]
    theta = torch.linalg.solve(phase_info.sum(dim=0), (phase_info @ p[use, -4:, None]).sum(dim=0))[:, 0]
    held = torch.where(use[:, None], p, p0).clone()
    held[:, -4:] = theta
    missed = (~use).nonzero().flatten()
    if missed.numel() > 0:
        start, _, _ = _levenberg_marquardt(frozen, held[missed], data[missed], _Weight.uniform(data[missed]), iterations,
                                           good_enough=0.1 * noise.relative)
        held = held.index_copy(0, missed, start)
    held, _, _ = _levenberg_marquardt(frozen, held, data, noise.weight(data), iterations, good_enough=1e-3)
    fitted, _ = model(held, False)
    residual = torch.sqrt((noise.weight(data)(fitted - data).abs() ** 2).mean(dim=(1, 2)) / 2.0)
    fitted_own, _ = model(p, False)
    own = torch.sqrt((noise.weight(data)(fitted_own - data).abs() ** 2).mean(dim=(1, 2)) / 2.0)
    keep = torch.isfinite(residual) & ((residual <= reliable_residual) | (residual < own))
    return torch.where(keep[:, None], held, p), theta


class _Masked:
    """A model whose masked-out parameters stay at their start (the LM step is zeroed there)."""

    def __init__(self, model: _Model, mask: torch.Tensor):
        self.model, self.mask = model, mask

    def valid(self, p):
        return self.model.valid(p)

    def __call__(self, p, jacobian):
        out, jac = self.model(p, jacobian)
        if jac is not None:
            jac = jac * self.mask
        return out, jac


def _fit(frozen, model, p0: torch.Tensor, data: torch.Tensor, noise: NoiseModel, iterations: int):
    """Two LM stages: every point weighed alike with the phase loading held (``frozen``), then
    everything free and weighed by the trace noise. Returns ``p, cost, iterations``."""
    # stage one only has to come near: within a tenth of the noise of a full-reflection point
    p, _, used1 = _levenberg_marquardt(frozen, p0, data, _Weight.uniform(data), iterations, good_enough=0.1 * noise.relative)
    p, cost, used2 = _levenberg_marquardt(model, p, data, noise.weight(data), iterations, good_enough=1e-3)
    return p, cost, used1 + used2


def _initial_phase(model: _Model, p0: torch.Tensor, data: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``(n, 4)`` phase loading from the skirts: the linear phase of ``S_meas / S_start`` fitted where the
    start reflects almost everything (|S11| > 0.9), as in Meng & Wu's de-embedding. Batched: the phase
    is unwrapped along the sweep and fitted by weighted least squares with weight 1 on those points."""
    nominal, _ = model(p0, False)
    out = torch.zeros(p0.shape[0], 4, dtype=p0.dtype, device=p0.device)
    basis = torch.stack((torch.ones_like(x), x), dim=1)  # (P, 2)
    for k, port in ((0, 0), (2, 2)):
        if port >= data.shape[1]:
            out[:, k : k + 2] = out[:, 0:2]
            continue
        angle = -torch.angle(data[:, port] / nominal[:, port])  # (n, P)
        step = torch.diff(angle, dim=1)
        step = torch.remainder(step + math.pi, 2 * math.pi) - math.pi
        unwrapped = torch.cat((angle[:, :1], angle[:, :1] + torch.cumsum(step, dim=1)), dim=1)
        far = (nominal[:, port].abs() > 0.9).to(p0.dtype)  # (n, P)
        normal = torch.einsum("np,pa,pb->nab", far, basis, basis) + 1e-9 * torch.eye(2, dtype=p0.dtype, device=p0.device)
        rhs = torch.einsum("np,pa,np->na", far, basis, unwrapped)
        coef = torch.linalg.solve(normal, rhs)
        coef[:, 0] = torch.remainder(coef[:, 0] + math.pi, 2 * math.pi) - math.pi
        out[:, k : k + 2] = torch.where((far.sum(dim=1) >= 4)[:, None], coef, torch.zeros_like(coef))
    return out


def _summary(matrix, loss, phase, fitted, data, noise: NoiseModel, reliable_residual, iterations, fbw) -> Extraction:
    normalised = noise.weight(data)(fitted - data).abs()
    # each complex point carries two real components of unit variance under the noise model
    residual = torch.sqrt((normalised**2).mean(dim=(1, 2)) / 2.0)
    residual_abs = torch.sqrt(((fitted - data).abs() ** 2).mean(dim=(1, 2)))
    db = lambda s: 20.0 * torch.log10(s.abs().clamp_min(1e-15))  # noqa: E731
    curves = min(2, data.shape[1])
    diff = (db(fitted[:, :curves]) - db(data[:, :curves])).abs()
    visible = db(data[:, :curves]) > noise.floor_db + 20.0
    diff = torch.where(visible, diff, torch.zeros_like(diff))
    fit_error_db = torch.sqrt((diff**2).sum(dim=(1, 2)) / visible.sum(dim=(1, 2)).clamp_min(1))
    worst = diff.amax(dim=(1, 2))
    reliable = torch.isfinite(residual) & (residual <= reliable_residual)
    return Extraction(matrix, loss, phase, residual, residual_abs, fit_error_db, worst, reliable, iterations, fbw)
