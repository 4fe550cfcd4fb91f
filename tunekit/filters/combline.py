"""``combline``: a combline (coaxial-cavity) filter solved as a circuit, a second physics beside ``coupling-matrix``.

Nothing here goes through a coupling matrix at run time: every sweep is a nodal analysis of TEM lines
and capacitances, per frequency point, batched over units x frequencies (``docs/physics.md``,
"Second physics: the combline circuit"). All admittances are normalised to the port admittance
``Y0 = 1 / 50 ohm``; a capacitance is held as its susceptance at the centre frequency, ``B = w0 C / Y0``,
and scales as ``f / f0``.

The circuit (nodes: the N open ends of the rods, then the two tap points):

- **resonator k**: a TEM line of characteristic admittance ``Yg`` short-circuited at the bottom, electrical
  length ``theta_k f / f0`` (``theta_k`` the unit's length at f0), with skin-effect loss
  ``alpha_k l sqrt(f / f0)``: a shorted stub of admittance ``Yg coth(gamma l)``, ``gamma l = alpha l + j theta``
  (``-j Yg cot theta`` lossless). At the open end: the post capacitance ``B_post`` and the tuning screw;
- **tuning screw**: a parallel-plate-like capacitance ``B_s(z) = B_s0 / (1 + e - z / z_c)`` (gap ``1 + e - z /
  z_c`` of its mid-travel value, ``e`` the unit's gap error, ``z_c`` the position where it would touch): the
  capacitance grows as 1 / gap, so the screw bites ``(1 - z/z_c)^-2`` times as hard as at mid travel. A
  fraction ``screw_fringe`` of it ends on each neighbouring rod (a mutual capacitance: cross-talk onto the
  neighbour's frequency and the coupling);
- **coupling**: rods i, j couple magnetically through a shorted coupled-line stub of admittance
  ``Ym coth(gamma l)`` between their open ends (the mutual part of the multi-conductor line's admittance
  matrix, ``Y_ij = +j Ym cot theta``), less an electric part, a mutual capacitance ``B_m`` between the
  open ends (``Y_ij -= j B_m``): ``J_ij(f) = Ym cot(theta f / f0) - B_m f / f0``, dispersive by construction;
- **coupling screw** (i, j): a grounded screw between the open ends: its capacitance ``B_c g(z)`` to each
  rod (loading both) and it draws ``eta B_c (g(z) - 1)`` out of their mutual capacitance, which raises the
  net coupling (``eta = 1 / (1 + loading)``);
- **taps**: port 1 on rod 1 and port 2 on rod N at a fraction ``t`` of the rod's length from the short: the
  rod is two line sections, short -> tap and tap -> open end;
- **parasitics**: a coupled-line stub between rods two apart (``next_coupling`` of the adjacent ones), and
  per unit seeded stubs between every pair the design leaves uncoupled;
- **ports**: 50 ohm at the taps; ``S = 2 Z - I`` from ``Z = (Y + G_port)^-1`` at the port nodes, then a
  residual delay per port (``S11 exp(-2 j w tau_1)``, ``S21 exp(-j w (tau_1 + tau_2))``).

Synthesis from the Chebyshev prototype (``design_circuit``): the slope parameter of every rod
``b = (theta0 / 2) csc^2(theta0) sum Y + (1/2) sum B``, the couplings ``J_ij = |M_ij| FBW sqrt(b_i b_j)``,
the taps where the external Q ``b / G_ext`` is ``1 / (FBW M_S1^2)``, the post capacitances that make
every rod resonate at f0 with its neighbours grounded; the screws sized so that at mid travel a
resonator screw moves its resonance by ``sensitivity`` normalised units per screw unit and a coupling
screw its coupling by ``coupling_sensitivity`` (the meanings of the ``coupling-matrix`` parameters, at
mid travel only: here the bite changes with depth, and every screw acts on more than its target).

Each unit's tuned screws ``z*`` are not drawn, they are solved for: from Dishal's start (every
coupling screw set for its coupling and every rod resonating at f0 with its neighbours grounded, in
closed form) a Levenberg-Marquardt fit of ``|S11|^2`` over the passband to the design's Chebyshev
curve, analytic Jacobian ``dZ = -X^T dY X``, float64, batched (``solve_tuned``). A unit whose fit does
not meet the spec is reported (``tuned_found`` False, ``tuned_margin_db``), not hidden.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, FilterParameterProblems, Sweep, validate_filter_fields
from tunekit.filters.frequency import FrequencyPlan
from tunekit.filters.params import ComblineParams, combline_table_problems, keyword_values
from tunekit.filters.presets import COMBLINE_GENERIC, COMBLINE_PRESETS, combline_values  # noqa: F401  (names kept here)
from tunekit.filters.screws import hash_normal
from tunekit.filters.synthesis import chebyshev_chain_matrix

PORT_OHM = 50.0

# COMBLINE_GENERIC and COMBLINE_PRESETS, the designs' values, live in tunekit.filters.presets (no torch).

# Streams of the per-unit draws (tunekit.filters.screws.hash_normal); never renumber.
_STREAM_LENGTH, _STREAM_GAP, _STREAM_Q, _STREAM_TAP, _STREAM_COUPLING, _STREAM_PARASITIC, _STREAM_DELAY = range(40, 47)


class ComblineParameterError(FilterParameterProblems):
    """Parameters of the combline model that do not fit together; holds every problem found."""

    kind = "combline"


class UntunedUnitsWarning(UserWarning):
    """Some units' tuned screws z* were not found (the fit does not meet the spec)."""


# -- design -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ComblineDesign:
    """Nominal element values of a combline filter (float64 numpy, normalised to Y0 = 1 / 50 ohm).

    Attributes:
        theta0: electrical length of every rod at f0, rad.
        line_admittance: ``Yg`` of every rod's line to ground.
        post: ``(N,)`` post susceptance ``B_post`` at f0.
        screw: ``(N,)`` tuning screw susceptance ``B_s0`` at mid travel, f0.
        pairs: ``(C, 2)`` the rod pairs of the coupling screws (0-based), empty without them.
        coupling_screw: ``(C,)`` ``B_c`` of each coupling screw.
        mutual_admittance: ``(N, N)`` ``Ym`` of the coupled-line stubs (symmetric, zero diagonal).
        mutual_susceptance: ``(N, N)`` ``B_m`` design mutual capacitances (electric coupling), at mid travel.
        tap: ``(2,)`` tap positions of ports 1 and 2, fraction of the rod length from the short.
        slope: ``(N,)`` susceptance slope parameter ``b`` of every rod.
        attenuation: ``(N,)`` ``alpha l`` at f0 that gives each rod alone the design Qu.
        matrix: ``(N+2, N+2)`` the prototype coupling matrix the circuit realises.
    """

    theta0: float
    line_admittance: float
    post: np.ndarray
    screw: np.ndarray
    pairs: np.ndarray
    coupling_screw: np.ndarray
    mutual_admittance: np.ndarray
    mutual_susceptance: np.ndarray
    tap: np.ndarray
    slope: np.ndarray
    attenuation: np.ndarray
    matrix: np.ndarray


def tap_conductance(y: float, theta0: float, fraction: float) -> tuple[float, float]:
    """Conductance and susceptance a 1 (Y0) port at ``fraction`` of a shorted rod's length puts on its open end.

    With ``a = fraction theta0`` and ``c = theta0 - a``, eliminating the tap node gives
    ``Y_top = -j y cot c + y^2 csc^2 c / (1 - j y (cot a + cot c))``.
    """
    a, c = fraction * theta0, (1.0 - fraction) * theta0
    s = 1.0 / math.tan(a) + 1.0 / math.tan(c)
    top = -1j * y / math.tan(c) + y * y / math.sin(c) ** 2 / (1.0 - 1j * y * s)
    return top.real, top.imag


def design_circuit(
    matrix: np.ndarray, fbw: float, *, theta0: float, line_admittance: float, sensitivity: float,
    coupling_sensitivity: float, loading: float, screw_contact: float, screw_fringe: float, next_coupling: float,
    electric_margin: float, coupling_screws: bool, screw_high: float, q_unloaded: float,
) -> ComblineDesign:
    """Element values that realise the chain coupling matrix ``matrix`` as a combline (module docstring).

    A fixed-point iteration: the slope parameters depend on the couplings and capacitances they size.

    Raises:
        ValueError: a design that cannot be built (a negative post capacitance, a tap off the rod).
    """
    order = matrix.shape[0] - 2
    if order < 2:
        raise ValueError(f"a combline needs at least 2 rods (one tap each), got order {order}")
    cot0, csc2 = 1.0 / math.tan(theta0), 1.0 / math.sin(theta0) ** 2
    eta = 1.0 / (1.0 + loading)
    g_high = 1.0 / (1.0 - screw_high / screw_contact)
    adjacent = np.array([(k, k + 1) for k in range(order - 1)])
    slope = np.full(order, 0.5 * line_admittance * (cot0 + theta0 * csc2))
    tap_g = np.zeros(2)
    tap_b = np.zeros(2)
    fraction = np.full(2, 0.05)
    q_external = 1.0 / (fbw * np.array([matrix[0, 1], matrix[order, order + 1]]) ** 2)
    for _ in range(60):
        screw = sensitivity * slope * fbw * screw_contact
        if coupling_screws:
            root = np.sqrt(slope[adjacent[:, 0]] * slope[adjacent[:, 1]])
            coupling_screw = coupling_sensitivity * screw_contact * fbw * root / eta
            electric = electric_margin * eta * coupling_screw * (g_high - 1.0)
        else:
            coupling_screw = np.zeros(0)
            electric = np.zeros(order - 1)
        mutual_b = np.zeros((order, order))
        mutual_y = np.zeros((order, order))
        for p, (i, j) in enumerate(adjacent):
            b_m = electric[p] + screw_fringe * (screw[i] + screw[j])
            coupling = abs(matrix[i + 1, j + 1]) * fbw * math.sqrt(slope[i] * slope[j])
            mutual_b[i, j] = mutual_b[j, i] = b_m
            mutual_y[i, j] = mutual_y[j, i] = (coupling + b_m) / cot0
        for k in range(order - 2):
            y_next = next_coupling * 0.5 * (mutual_y[k, k + 1] + mutual_y[k + 1, k + 2])
            mutual_y[k, k + 2] = mutual_y[k + 2, k] = y_next
        grounded = np.zeros(order)  # coupling screws' capacitance to each rod
        for p, (i, j) in enumerate(adjacent[: len(coupling_screw)]):
            grounded[i] += coupling_screw[p]
            grounded[j] += coupling_screw[p]
        y_total = line_admittance + mutual_y.sum(axis=1)
        tap_shift = np.zeros(order)
        tap_shift[0] += tap_b[0]
        tap_shift[-1] += tap_b[1]
        # the port moves the rod's susceptance at its open end: the post makes up for it
        post = cot0 * y_total - screw - grounded - mutual_b.sum(axis=1) - tap_shift
        slope = 0.5 * theta0 * csc2 * y_total + 0.5 * cot0 * y_total
        for p, k in enumerate((0, order - 1)):
            target = slope[k] / q_external[p]
            fraction[p] = _tap_fraction(line_admittance, theta0, target)
            g, b = tap_conductance(line_admittance, theta0, fraction[p])
            tap_g[p], tap_b[p] = g, b + line_admittance * cot0
    if (post <= 0).any():
        k = int(np.argmin(post))
        raise ValueError(f"rod {k + 1} would need a negative post capacitance ({post[k]:.3g} Y0); shorten "
                         "filter.line_length_deg or lower filter.sensitivity / filter.coupling_sensitivity")
    attenuation = slope / (q_unloaded * y_total * csc2) if math.isfinite(q_unloaded) else np.zeros(order)
    return ComblineDesign(theta0, line_admittance, post, screw, adjacent[: len(coupling_screw)].reshape(-1, 2),
                          coupling_screw, mutual_y, mutual_b, fraction.copy(), slope, attenuation, matrix)


def _tap_fraction(y: float, theta0: float, target: float) -> float:
    """The tap fraction whose conductance at the open end is ``target`` (it grows from the short)."""
    grid = np.linspace(1e-4, 0.95, 400)
    values = np.array([tap_conductance(y, theta0, t)[0] for t in grid])
    above = np.flatnonzero(values >= target)
    if not len(above) or above[0] == 0:
        raise ValueError(f"no tap position gives the external Q (conductance {target:.3g} Y0 at the open end); "
                         "change filter.line_impedance_ohm or filter.line_length_deg")
    lo, hi = grid[above[0] - 1], grid[above[0]]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if tap_conductance(y, theta0, mid)[0] < target else (lo, mid)
    return 0.5 * (lo + hi)


def chebyshev_reflection_power(lam: torch.Tensor, order: int, return_loss_db: float) -> torch.Tensor:
    """``|S11|^2 = eps^2 T_N^2 / (1 + eps^2 T_N^2)`` of the lossless all-pole Chebyshev prototype at ``lam``."""
    level = 10.0 ** (-return_loss_db / 10.0)
    eps2 = level / (1.0 - level)
    x = lam.clamp(-1.0, 1.0)
    inside = torch.cos(order * torch.arccos(x))
    outside = torch.cosh(order * torch.arccosh(lam.abs().clamp_min(1.0)))
    t = torch.where(lam.abs() <= 1.0, inside, outside)
    return eps2 * t * t / (1.0 + eps2 * t * t)


# -- the filter model ---------------------------------------------------------------------------


class ComblineFilter(FilterModel):
    """A combline (coaxial-cavity) filter: shorted TEM rods loaded by capacitive tuning screws, solved as a circuit.

    The second physics of ``docs/physics.md``: the same passband, spec and screws as the
    ``coupling-matrix`` preset of the same name (``paper-4``, ``chebyshev-6`` with its coupling screws,
    ``cavity-12`` with coupling screws), but a different law from screws to response: capacitive screws
    that bite harder deep in, coupling screws that load their rods, resonator screws that pull their
    neighbours, couplings that change across the band, a Qu per rod, parasitic couplings and a residual
    port delay. Each unit's tuned screws ``z*`` are solved for numerically (``solve_tuned``).

    Keyword parameters: the fields of ``ComblineParams`` (``tunekit.filters.params``; ``tunekit list
    filter combline`` shows them with the value each takes from the presets).
    """

    Params = ComblineParams

    def __init__(self, *, dtype: str = ComblineParams.model_fields["dtype"].default, device: str | torch.device = "cpu",
                 **params: Any):
        # dtype is named so that a caller may set it at build time (the response command builds in float64)
        params["dtype"] = dtype
        fields = keyword_values(ComblineParams, params, type(self).__name__)
        preset, dtype = fields["preset"], fields["dtype"]
        given = {k: v for k, v in fields.items() if v is not None}
        validate_filter_fields(type(self), given, ComblineParameterError)
        self.preset = preset
        values = combline_values(preset, given)
        self.values = values
        self.device = torch.device(device)
        self.dtype = torch.float64 if dtype == "float64" else torch.float32
        problems = combline_table_problems(values)
        if problems:
            raise ComblineParameterError(problems)

        f1, f2 = values["passband_mhz"]
        self.plan = FrequencyPlan.from_edges(float(f1), float(f2), float(values["span_mhz"]), int(values["num_points"]))
        order = int(values["order"])
        self.order = order
        fbw = self.plan.fractional_bandwidth
        try:
            self.design = design_circuit(
                chebyshev_chain_matrix(order, float(values["design_return_loss_db"])), fbw,
                theta0=math.radians(float(values["line_length_deg"])),
                line_admittance=PORT_OHM / float(values["line_impedance_ohm"]),
                sensitivity=float(values["sensitivity"]), coupling_sensitivity=float(values["coupling_sensitivity"]),
                loading=float(values["loading"]), screw_contact=float(values["screw_contact"]),
                screw_fringe=float(values["screw_fringe"]), next_coupling=float(values["next_coupling"]),
                electric_margin=float(values["electric_margin"]), coupling_screws=values["coupling_screws"],
                screw_high=float(values["screw_limit"]), q_unloaded=float(values["q_unloaded"]),
            )
        except ValueError as exc:
            raise ComblineParameterError([str(exc)]) from None
        d = self.design
        self.num_coupling_screws = len(d.pairs)
        self.num_screws = order + self.num_coupling_screws
        self.screw_names = [f"R{k}" for k in range(1, order + 1)] + [f"C{i + 1}-{j + 1}" for i, j in d.pairs]
        limit = float(values["screw_limit"])
        self.screw_low = torch.full((self.num_screws,), -limit, dtype=self.dtype, device=self.device)
        self.screw_high = torch.full((self.num_screws,), limit, dtype=self.dtype, device=self.device)
        self.frequencies_mhz = self.plan.frequencies_mhz(self.dtype, self.device)
        self.spec = self.plan.spec(float(values["return_loss_db"]))
        self._f64 = self.plan.frequencies_mhz(torch.float64, self.device)
        self._inband = self.spec.passband_mask(self._f64)
        self._eta = 1.0 / (1.0 + float(values["loading"]))
        self._set_design(d)
        as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64), device=self.device)  # noqa: E731
        self._pairs = torch.as_tensor(d.pairs, dtype=torch.int64, device=self.device).reshape(-1, 2)
        adjacency = np.zeros((order, order))
        for k in range(order - 1):
            adjacency[k, k + 1] = adjacency[k + 1, k] = 1.0
        self._adjacent = as_t(adjacency)
        upper = np.triu_indices(order, k=1)
        self._upper = (torch.as_tensor(upper[0], device=self.device), torch.as_tensor(upper[1], device=self.device))
        self._target = chebyshev_reflection_power(self.plan.lam(self._f64[self._inband]), order,
                                                  float(values["design_return_loss_db"]))
        self._polish()
        # the nominal unit (no manufacturing error) must meet its spec at mid travel
        nominal = self._nominal_unit()
        margin = float(self.spec.margin_db(self._sweep(torch.zeros(1, self.num_screws, dtype=torch.float64,
                                                                    device=self.device), nominal))[0])
        self.nominal_margin_db = margin
        if margin < 0:
            raise ComblineParameterError([
                f"the nominal design misses its spec by {-margin:.2f} dB at mid travel (worst in-band return loss "
                f"{margin + self.spec.return_loss_db:.2f} dB); raise filter.design_return_loss_db or filter.q_unloaded, "
                "or loosen filter.return_loss_db"])

    # -- FilterModel ---------------------------------------------------------------------------

    def units(self, seeds: torch.Tensor | list[int] | int) -> TensorDict:
        """Units with these ``(n,)`` seeds, batch ``(n,)``, each with its solved tuned screws.

        Fields: ``seed``; ``theta`` ``(n, N)`` rod lengths at f0 (rad); ``gap_error`` ``(n, m)``;
        ``attenuation`` ``(n, N)`` ``alpha l`` at f0; ``tap`` ``(n, 2)``; ``mutual_admittance`` ``(n, N, N)``;
        ``port_delay_ps`` ``(n, 2)``; ``tuned_screws`` ``(n, m)`` z*; ``tuned_margin_db`` ``(n,)`` the spec
        margin there; ``tuned_found`` ``(n,)`` bool, whether it meets the spec (``solve_tuned``).
        """
        seeds = torch.as_tensor(seeds, dtype=torch.int64).reshape(-1).to(self.device)
        units = self._manufacture(seeds)
        tuned, margin = self.solve_tuned(units)
        units["tuned_screws"] = tuned.to(self.dtype)
        units["tuned_margin_db"] = margin.to(self.dtype)
        units["tuned_found"] = margin >= 0
        return units

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        """Sweep of each unit at ``(n, m)`` screw positions (a batch-1 ``units`` serves every row)."""
        screws = self.screw_positions(screws, "combline").to(torch.float64)
        sweep = self._sweep(screws, units)
        complex_dtype = torch.complex128 if self.dtype == torch.float64 else torch.complex64
        return Sweep(self.frequencies_mhz, sweep.s11.to(complex_dtype), sweep.s21.to(complex_dtype),
                     sweep.s22.to(complex_dtype))

    def tuned_screws(self, units: TensorDict) -> torch.Tensor:
        """``(n, m)`` each unit's solved z*; warns (``UntunedUnitsWarning``) naming units where it fails the spec."""
        found = units["tuned_found"]
        if not bool(found.all()):
            bad = (~found).nonzero().flatten()
            seeds = units["seed"][bad].tolist()
            margins = units["tuned_margin_db"][bad].tolist()
            warnings.warn(f"combline: no tuned screws meet the spec for {len(seeds)} unit(s), seeds {seeds[:10]} "
                          f"(best margins {', '.join(f'{m:+.2f}' for m in margins[:10])} dB); their z* is the best fit "
                          "found", UntunedUnitsWarning, stacklevel=2)
        return units["tuned_screws"].clone()

    # -- beyond the interface ------------------------------------------------------------------

    def s_matrix(self, screws: torch.Tensor, units: TensorDict, frequencies_mhz: torch.Tensor | None = None) -> torch.Tensor:
        """``(n, P, 2, 2)`` complex128 S-matrix at the reference planes (port delays included)."""
        screws = self.screw_positions(screws, "combline").to(torch.float64)
        f = self._f64 if frequencies_mhz is None else torch.as_tensor(frequencies_mhz, dtype=torch.float64, device=self.device)
        s, _ = self._solve(screws, self._expand(units, screws.shape[0]), f)
        return self._delay(s, self._expand(units, screws.shape[0]), f)

    def resonance_mhz(self, screws: torch.Tensor, units: TensorDict, points: int = 801) -> torch.Tensor:
        """``(n, N)`` each rod's resonant frequency with its neighbours grounded (Dishal's measurement), MHz.

        The zero crossing of the rod's susceptance (tap nodes loaded by their ports) on a grid of
        ``points`` over ``f0 (1 +- 2 FBW)``, linearly interpolated; NaN where it lies outside.
        """
        screws = self.screw_positions(screws, "combline").to(torch.float64)
        units = self._expand(units, screws.shape[0])
        f0, fbw = self.plan.centre_mhz, self.plan.fractional_bandwidth
        f = torch.linspace(f0 * (1 - 2 * fbw), f0 * (1 + 2 * fbw), points, dtype=torch.float64, device=self.device)
        b = torch.diagonal(self._reduce_taps(self._admittance(screws, units, f)), dim1=-2, dim2=-1).imag  # (n, P, N)
        crossing = (b[:, :-1] < 0) & (b[:, 1:] >= 0)  # the susceptance rises through its resonance
        first = crossing.to(torch.int8).argmax(dim=1)  # 0 where there is none (masked below)
        b0, b1 = b.gather(1, first[:, None]).squeeze(1), b.gather(1, first[:, None] + 1).squeeze(1)
        fa, fb = f[first], f[first + 1]
        found = fa + (fb - fa) * (-b0) / (b1 - b0)
        return torch.where(crossing.any(dim=1), found, torch.full_like(found, math.nan))

    def solve_tuned(self, units: TensorDict, iterations: int = 20) -> tuple[torch.Tensor, torch.Tensor]:
        """``(n, m)`` tuned screws z* and ``(n,)`` the spec margin (dB) there, float64.

        Dishal's start (``dishal_start``), then Levenberg-Marquardt on ``r = (|S11|^2 - |S11_cheb|^2) / level``
        over the passband points (``level`` the design's ripple power), z kept within the screw limits.
        Each unit's steps depend on it alone (its own damping, its own stop), so a unit's z* is the same in
        any batch.
        """
        z = self.dishal_start(units)
        n = z.shape[0]
        low, high = self.screw_low.double(), self.screw_high.double()
        level = 10.0 ** (-float(self.values["design_return_loss_db"]) / 10.0)
        f = self._f64[self._inband]

        def residual(positions, jacobian):
            s, x = self._solve(positions, units, f)
            power = s[..., 0, 0].abs() ** 2
            r = (power - self._target) / level
            if not jacobian:
                return r, None
            ds11 = self._ds11(positions, units, f, x)  # (n, P, m)
            j = 2.0 * (s[..., 0, 0, None].conj() * ds11).real / level
            return r, j

        damping = torch.full((n,), 1e-3, dtype=torch.float64, device=self.device)
        active = torch.ones(n, dtype=torch.bool, device=self.device)
        r, j = residual(z, True)
        cost = (r * r).sum(dim=1)
        eye = torch.eye(self.num_screws, dtype=torch.float64, device=self.device)
        for _ in range(iterations):
            # products summed elementwise, not bmm: a batched matmul's blocking depends on the batch size,
            # and a unit's z* must not
            jtj = (j[..., :, None] * j[..., None, :]).sum(dim=1)
            scale = torch.diagonal(jtj, dim1=1, dim2=2).clamp_min(1e-12)
            a = jtj + damping[:, None, None] * (scale[:, :, None] * eye)
            step = torch.linalg.solve(a, -(j * r[..., None]).sum(dim=1))
            trial = torch.minimum(torch.maximum(z + step, low), high)
            moved = (trial - z).abs().amax(dim=1)
            r_new, _ = residual(trial, False)
            cost_new = (r_new * r_new).sum(dim=1)
            accept = active & (cost_new < cost)
            z = torch.where(accept[:, None], trial, z)
            improvement = torch.where(accept, (cost - cost_new) / cost.clamp_min(1e-300), torch.zeros_like(cost))
            cost = torch.where(accept, cost_new, cost)
            damping = torch.where(accept, damping / 3.0, damping * 4.0).clamp(1e-9, 1e9)
            done = (accept & ((improvement < 1e-9) | (moved < 1e-8))) | (~accept & (damping >= 1e9))
            active = active & ~done
            if not bool(active.any()):
                break
            r, j = residual(z, True)
        # Rounded to 1e-6 screw units (a robot step is about 5e-6) and the margin to 1e-6 dB: the
        # elementwise complex kernels split a batch into SIMD chunks by its size, which moves the last
        # bits (1e-16), and a unit must come out the same in any batch.
        z = torch.minimum(torch.maximum(torch.round(z * 1e6) / 1e6, low), high)
        margin = self.spec.margin_db(self._sweep(z, units))
        margin = torch.where(torch.isfinite(margin), torch.round(margin * 1e6) / 1e6, torch.full_like(margin, -math.inf))
        return z, margin

    def dishal_start(self, units: TensorDict) -> torch.Tensor:
        """``(n, m)`` Dishal's tuned guess: each coupling screw set for its design coupling at f0, then each rod
        resonating at f0 with its neighbours grounded, both in closed form through ``g = 1 / (1 + e - z / z_c)``."""
        n = units.batch_size[0]
        zc = float(self.values["screw_contact"])
        gap = units["gap_error"].double()
        slope = torch.as_tensor(self.design.slope, dtype=torch.float64, device=self.device)
        nr = self.order
        z = torch.zeros(n, self.num_screws, dtype=torch.float64, device=self.device)
        ym = units["mutual_admittance"].double()
        cot_pair = 1.0 / torch.tan(0.5 * (units["theta"][:, :, None] + units["theta"][:, None, :]).double())

        def g_of(z_, e):
            return 1.0 / (1.0 + e - z_ / zc)

        def z_of(g, e):
            return zc * (1.0 + e - 1.0 / g)

        screw_g = g_of(torch.zeros(n, nr, dtype=torch.float64, device=self.device), gap[:, :nr])
        if self.num_coupling_screws:
            i, j = self._pairs[:, 0], self._pairs[:, 1]
            e_c = gap[:, nr:]
            fringe = float(self.values["screw_fringe"])
            b_m_rest = self._mutual_b[i, j] - fringe * (self._screw[i] + self._screw[j]) \
                + fringe * (self._screw[i] * screw_g[:, i] + self._screw[j] * screw_g[:, j])
            target = torch.as_tensor(np.abs(self.design.matrix[1:-1, 1:-1]), dtype=torch.float64,
                                     device=self.device)[i, j] * self.plan.fractional_bandwidth * torch.sqrt(slope[i] * slope[j])
            # J = Ym cot - (B_m - eta Bc (g - 1))  ->  g
            g_c = 1.0 + (target - ym[:, i, j] * cot_pair[:, i, j] + b_m_rest) / (self._eta * self._coupling_screw)
            z[:, nr:] = z_of(g_c.clamp_min(0.05), e_c)
        z = torch.minimum(torch.maximum(z, self.screw_low.double()), self.screw_high.double())
        # diagonal susceptance of each rod at f0 with the tap nodes loaded by their ports, neighbours grounded
        y = self._admittance(z, units, self._centre())[:, 0]  # (n, K, K)
        reduced = self._reduce_taps(y)
        off = torch.diagonal(reduced, dim1=-2, dim2=-1).imag  # must become 0
        per_unit_g = self._screw * (1.0 + float(self.values["screw_fringe"]) * self._adjacent.sum(dim=1))
        g_new = g_of(z[:, :nr], gap[:, :nr]) - off / per_unit_g
        g_new = g_new.clamp_min(0.05)
        z[:, :nr] = z_of(g_new, gap[:, :nr])
        return torch.minimum(torch.maximum(z, self.screw_low.double()), self.screw_high.double())

    # -- the circuit ---------------------------------------------------------------------------

    def _set_design(self, design: ComblineDesign) -> None:
        self.design = design
        as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64), device=self.device)  # noqa: E731
        self._post, self._screw, self._coupling_screw = as_t(design.post), as_t(design.screw), as_t(design.coupling_screw)
        self._mutual_b = as_t(design.mutual_susceptance)

    def _polish(self, rounds: int = 2) -> None:
        """Tune the nominal circuit and build that into the design, so mid travel is its tuned point.

        The narrowband synthesis leaves a dispersive circuit a little off (a designer's prototype needs
        tuning too): the nominal unit's solved z* is absorbed exactly into the posts and the mutual
        capacitances (``B_post += B_s0 (g - 1)`` and the like), which keeps every screw's mid-travel bite.
        """
        zc = float(self.values["screw_contact"])
        fringe = float(self.values["screw_fringe"])
        nr = self.order
        for _ in range(rounds):
            z, _ = self.solve_tuned(self._nominal_unit())
            g = (1.0 / (1.0 - z[0] / zc)).cpu().numpy()
            d = self.design
            post = d.post + d.screw * (g[:nr] - 1.0)
            mutual = d.mutual_susceptance.copy()
            for k in range(nr - 1):
                shift = fringe * (d.screw[k] * (g[k] - 1.0) + d.screw[k + 1] * (g[k + 1] - 1.0))
                mutual[k, k + 1] += shift
                mutual[k + 1, k] += shift
            for p, (i, j) in enumerate(d.pairs):
                post[i] += d.coupling_screw[p] * (g[nr + p] - 1.0)
                post[j] += d.coupling_screw[p] * (g[nr + p] - 1.0)
                mutual[i, j] -= self._eta * d.coupling_screw[p] * (g[nr + p] - 1.0)
                mutual[j, i] = mutual[i, j]
            self._set_design(replace(d, post=post, mutual_susceptance=mutual))
        if len(self.design.pairs):
            g_high = 1.0 / (1.0 - float(self.values["screw_limit"]) / zc)
            i, j = self.design.pairs[:, 0], self.design.pairs[:, 1]
            least = self.design.mutual_susceptance[i, j] - self._eta * self.design.coupling_screw * (g_high - 1.0)
            if (least <= 0).any():
                p = int(np.argmin(least))
                raise ComblineParameterError([
                    f"coupling screw {self.screw_names[nr + p]} would draw more than the rods' whole mutual "
                    f"capacitance at its upper limit; raise filter.electric_margin"])
        if (self.design.post <= 0).any():
            raise ComblineParameterError(["the tuned nominal design needs a negative post capacitance; shorten "
                                          "filter.line_length_deg or lower filter.sensitivity"])

    def _centre(self) -> torch.Tensor:
        return torch.tensor([self.plan.centre_mhz], dtype=torch.float64, device=self.device)

    def _nominal_unit(self) -> TensorDict:
        n, m, d = 1, self.num_screws, self.design
        return TensorDict({
            "seed": torch.zeros(n, dtype=torch.int64, device=self.device),
            "theta": torch.full((n, self.order), d.theta0, dtype=torch.float64, device=self.device),
            "gap_error": torch.zeros(n, m, dtype=torch.float64, device=self.device),
            "attenuation": torch.as_tensor(d.attenuation, device=self.device)[None].clone(),
            "tap": torch.as_tensor(d.tap, device=self.device)[None].clone(),
            "mutual_admittance": torch.as_tensor(d.mutual_admittance, device=self.device)[None].clone(),
            "port_delay_ps": torch.zeros(n, 2, dtype=torch.float64, device=self.device),
        }, batch_size=[n], device=self.device)

    def _manufacture(self, seeds: torch.Tensor) -> TensorDict:
        v, d = self.values, self.design
        n, nr, m = seeds.shape[0], self.order, self.num_screws
        dev = self.device

        def normal(stream: int, count: int) -> torch.Tensor:
            return hash_normal(seeds, stream, count).to(dev)

        theta = d.theta0 * (1.0 + float(v["length_spread"]) * normal(_STREAM_LENGTH, nr))
        gap = float(v["gap_spread"]) * normal(_STREAM_GAP, m)
        attenuation = torch.as_tensor(d.attenuation, device=dev) * torch.exp(-float(v["q_spread"]) * normal(_STREAM_Q, nr))
        tap = torch.as_tensor(d.tap, device=dev) * (1.0 + float(v["tap_spread"]) * normal(_STREAM_TAP, 2))
        base = torch.as_tensor(d.mutual_admittance, device=dev)
        rows, cols = np.triu_indices(nr, k=1)
        r_, c_ = torch.as_tensor(rows, device=dev), torch.as_tensor(cols, device=dev)
        spread = float(v["coupling_spread"]) * normal(_STREAM_COUPLING, len(rows))
        # an uncoupled pair gets a parasitic stub: sigma normalised coupling units at f0
        slope = torch.as_tensor(d.slope, device=dev)
        unit = self.plan.fractional_bandwidth * torch.sqrt(slope[r_] * slope[c_]) * math.tan(d.theta0)
        parasitic = float(v["parasitic_coupling"]) * unit * normal(_STREAM_PARASITIC, len(rows))
        coupled = base[r_, c_] != 0
        values = torch.where(coupled, base[r_, c_] * (1.0 + spread), parasitic.abs())
        mutual = torch.zeros(n, nr, nr, dtype=torch.float64, device=dev)
        mutual[:, r_, c_] = values
        mutual[:, c_, r_] = values
        delay = float(v["port_delay_ps"]) + float(v["port_delay_spread_ps"]) * normal(_STREAM_DELAY, 2)
        return TensorDict({"seed": seeds, "theta": theta, "gap_error": gap, "attenuation": attenuation, "tap": tap,
                           "mutual_admittance": mutual, "port_delay_ps": delay}, batch_size=[n], device=dev)

    @staticmethod
    def _expand(units: TensorDict, n: int) -> TensorDict:
        return units.expand(n) if units.batch_size[0] == 1 and n != 1 else units

    def _sweep(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        """float64 sweep at the model's frequencies with the port delays."""
        units = self._expand(units, screws.shape[0])
        s, _ = self._solve(screws, units, self._f64)
        s = self._delay(s, units, self._f64)
        return Sweep(self._f64, s[..., 0, 0], s[..., 1, 0], s[..., 1, 1])

    def _delay(self, s: torch.Tensor, units: TensorDict, f: torch.Tensor) -> torch.Tensor:
        tau = units["port_delay_ps"].double() * 1e-12  # (n, 2)
        w = 2.0 * math.pi * f * 1e6  # (P,)
        phase = torch.exp(-1j * w[None, :, None] * tau[:, None, :])  # (n, P, 2): one pass per port
        return s * phase[..., :, None] * phase[..., None, :]

    def _g(self, screws: torch.Tensor, units: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(n, m)`` gap factors ``g = 1 / (1 + e - z / z_c)`` and their derivatives ``dg/dz = g^2 / z_c``."""
        zc = float(self.values["screw_contact"])
        g = 1.0 / (1.0 + units["gap_error"].double() - screws / zc)
        return g, g * g / zc

    def _admittance(self, screws: torch.Tensor, units: TensorDict, f: torch.Tensor) -> torch.Tensor:
        """``(n, P, N+2, N+2)`` complex128 nodal admittance matrix (nodes: rods' open ends, taps; no ports)."""
        nr, d = self.order, self.design
        n, p = screws.shape[0], f.shape[0]
        ratio = (f / self.plan.centre_mhz)[None, :, None]  # (1, P, 1)
        theta = units["theta"].double()[:, None, :] * ratio  # (n, P, N)
        loss = units["attenuation"].double()[:, None, :] * torch.sqrt(ratio)
        gamma = torch.complex(loss, theta)  # gamma l of every rod
        g, _ = self._g(screws, units)
        caps = self._post + self._screw * g[:, :nr]  # (n, N) to ground at f0
        fringe = float(self.values["screw_fringe"])
        b_mutual = self._mutual_b.expand(n, nr, nr).clone()
        s_g = self._screw * g[:, :nr]
        b_mutual = b_mutual + fringe * self._adjacent * ((s_g - self._screw)[:, :, None] + (s_g - self._screw)[:, None, :])
        if self.num_coupling_screws:
            i, j = self._pairs[:, 0], self._pairs[:, 1]
            g_c = g[:, nr:]
            caps = caps.index_add(1, i, self._coupling_screw * g_c).index_add(1, j, self._coupling_screw * g_c)
            drawn = self._eta * self._coupling_screw * (g_c - 1.0)
            b_mutual[:, i, j] = b_mutual[:, i, j] - drawn
            b_mutual[:, j, i] = b_mutual[:, j, i] - drawn
        # coupled-line stubs between open ends, at the pair's mean length and loss
        rows, cols = self._upper
        gamma_pair = 0.5 * (gamma[..., rows] + gamma[..., cols])  # (n, P, pairs)
        y_pair = units["mutual_admittance"].double()[:, None, rows, cols] / torch.tanh(gamma_pair) \
            + 1j * b_mutual[:, None, rows, cols] * ratio  # element admittances
        y_mut = torch.zeros(n, p, nr, nr, dtype=torch.complex128, device=self.device)
        y_mut[..., rows, cols] = y_pair
        y_mut[..., cols, rows] = y_pair
        size = nr + 2
        y = torch.zeros(n, p, size, size, dtype=torch.complex128, device=self.device)
        top = y[..., :nr, :nr]
        top -= y_mut
        diag = y_mut.sum(dim=-1) + 1j * caps[:, None, :] * ratio  # (n, P, N)
        yg = d.line_admittance
        tapped = torch.zeros(nr, dtype=torch.bool, device=self.device)
        tapped[0] = tapped[-1] = True
        diag = diag + torch.where(tapped, torch.zeros_like(gamma), yg / torch.tanh(gamma))
        idx = torch.arange(nr, device=self.device)
        y[..., idx, idx] += diag
        tap = units["tap"].double()  # (n, 2)
        for port, rod in enumerate((0, nr - 1)):
            t = tap[:, port][:, None]
            short_part = gamma[..., rod] * t  # short -> tap
            open_part = gamma[..., rod] * (1.0 - t)  # tap -> open end
            node = nr + port
            y[..., node, node] += yg / torch.tanh(short_part) + yg / torch.tanh(open_part)
            y[..., rod, rod] += yg / torch.tanh(open_part)
            y[..., node, rod] -= yg / torch.sinh(open_part)
            y[..., rod, node] -= yg / torch.sinh(open_part)
        return y

    def _reduce_taps(self, y: torch.Tensor) -> torch.Tensor:
        """The rods' block with the tap nodes (port-loaded) eliminated, ``(..., N, N)``."""
        nr = self.order
        port = y[..., nr:, nr:] + torch.eye(2, dtype=y.dtype, device=y.device)
        through = torch.linalg.solve(port, y[..., nr:, :nr])  # (..., 2, N)
        return y[..., :nr, :nr] - (y[..., :nr, nr:, None] * through[..., None, :, :]).sum(dim=-2)

    def _solve(self, screws: torch.Tensor, units: TensorDict, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(n, P, 2, 2)`` S-matrix without port delays, and ``(n, P, K, 2)`` the node voltages per port."""
        y = self._admittance(screws, units, f)
        nr = self.order
        idx = torch.arange(nr, nr + 2, device=self.device)
        y[..., idx, idx] += 1.0  # the 50 ohm ports
        rhs = torch.zeros(*y.shape[:-1], 2, dtype=y.dtype, device=self.device)
        rhs[..., nr, 0] = 1.0
        rhs[..., nr + 1, 1] = 1.0
        x = torch.linalg.solve(y, rhs)
        z = x[..., nr:, :]
        s = 2.0 * z - torch.eye(2, dtype=y.dtype, device=self.device)
        return s, x

    def _ds11(self, screws: torch.Tensor, units: TensorDict, f: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``(n, P, m)`` dS11/dz from ``dZ = -X^T (dY/dz) X`` (X the port-1 node voltages)."""
        nr = self.order
        ratio = (f / self.plan.centre_mhz)[None, :, None]
        _, dg = self._g(screws, units)
        v = x[..., :nr, 0]  # (n, P, N) open-end voltages for port 1
        fringe = float(self.values["screw_fringe"])
        grounded = 1j * ratio * (self._screw * dg[:, :nr])[:, None, :]  # dY of each screw's own ground part
        d_res = grounded * v * v
        for shift in (1, -1):  # the fringe: a mutual element to each neighbour
            nb = torch.roll(v, shifts=-shift, dims=-1)
            valid = torch.zeros(nr, dtype=torch.float64, device=self.device)
            if shift == 1:
                valid[:-1] = 1.0
            else:
                valid[1:] = 1.0
            d_res = d_res + fringe * grounded * valid * (v - nb) ** 2
        parts = [d_res]
        if self.num_coupling_screws:
            i, j = self._pairs[:, 0], self._pairs[:, 1]
            c = 1j * ratio * (self._coupling_screw * dg[:, nr:])[:, None, :]
            d_c = c * (v[..., i] ** 2 + v[..., j] ** 2) - self._eta * c * (v[..., i] - v[..., j]) ** 2
            parts.append(d_c)
        return -2.0 * torch.cat(parts, dim=-1)

