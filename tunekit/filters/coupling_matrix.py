"""``coupling-matrix``: a cavity filter simulated by its coupling matrix and a screw model."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import pydantic
import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, FilterParameterProblems, Sweep, validate_filter_fields
from tunekit.filters.bench import BenchEffects
from tunekit.filters.designer import (
    add_port_coupling_screws,
    guide_coupling_scale,
    name_non_resonating_screws,
    parasitic_couplings,
    per_resonator_losses,
)
from tunekit.filters.frequency import FrequencyPlan
from tunekit.filters.identified import (
    apply_delay,
    draw_spreads,
    identified_monotonic_problems,
    identified_screw_model,
    shape_problems,
    spread_basis,
    spread_change,
)
from tunekit.filters.params import (CouplingMatrixParams, design_order, designer_option_problems, keyword_values,
                                    plan_sweep, screw_count_problems)
from tunekit.filters.presets import preset_values
from tunekit.filters.response import resonator_loss, response
from tunekit.filters.screws import (
    build_screw_model,
    inner_couplings,
    manufacture,
    monotonic_problems,
    screw_basis,
    screw_matrix,
)
from tunekit.filters.synthesis import generalised_chebyshev_matrix

if TYPE_CHECKING:
    from tensordict import TensorDict


# A screw set pushed to one end of its travel must leave the filter far out of tune: its worst
# in-band return loss at most this, dB (a real detuned filter reflects almost everything in band).
CORNER_RETURN_LOSS_DB = 3.0
# ... and not only for the nominal unit: also for a unit this many standard deviations of the
# manufacturing spread out in the direction that brings the corner nearest to tune.
CORNER_SPREAD_SIGMAS = 2.0


class FilterParameterError(FilterParameterProblems):
    """Parameters of a filter model that do not fit together; holds every problem found."""

    kind = "coupling-matrix"


class NonFiniteResponseError(TunekitError):
    """A filter state whose response came out NaN or Inf."""

    exit_code = 1


class CouplingMatrixFilter(FilterModel):
    """A cavity filter simulated by its N+2 coupling matrix, tuned by resonator and coupling screws.

    The design comes from a preset, from synthesis (Chebyshev, or generalised Chebyshev with
    transmission zeros, folded), or from an explicit matrix. Screw positions map to the matrix by
    ``M(z) = M_ideal + dM + sum d_k D_k + sum q_k Q_k`` with ``d_k = s_k (z_k - z*_k)`` and
    ``q_k = 0.5 s_k (z_k^2 - z*_k^2)`` (``tunekit.filters.screws``, ``docs/physics.md`` "Screw model");
    each unit (seed) has its own tuned positions ``z*``, sensitivity scales ``s`` and coupling errors
    ``dM``. Every parameter left unset takes the preset's value. Refused at construction: a screw that
    turns back within its travel, and screws too weak to detune the filter at the ends of their travel
    (all at the low limit, or all at the high limit, must leave the nominal unit's worst in-band
    return loss at most ``CORNER_RETURN_LOSS_DB`` = 3 dB).

    Keyword parameters: the fields of ``CouplingMatrixParams`` (``tunekit.filters.params``; ``tunekit
    list filter coupling-matrix`` shows them with the value each takes from the presets).
    """

    Params = CouplingMatrixParams

    def __init__(self, *, dtype: str = CouplingMatrixParams.model_fields["dtype"].default, device: str | torch.device = "cpu",
                 **params: Any):
        # dtype is named so that a caller may set it at build time (the response command builds in float64)
        params["dtype"] = dtype
        if isinstance(params.get("bench"), pydantic.BaseModel):  # a BenchEffects
            params["bench"] = params["bench"].model_dump()
        fields = keyword_values(CouplingMatrixParams, params, type(self).__name__)
        preset, bench, check_corners, dtype = (fields[k] for k in ("preset", "bench", "check_corners", "dtype"))
        given = {k: v for k, v in fields.items() if v is not None}
        validate_filter_fields(type(self), given, FilterParameterError)
        self.bench_effects = None if bench is None else BenchEffects.model_validate(bench)
        given.pop("bench", None)
        preset = None if preset == "none" else preset
        self.preset = preset
        values = preset_values(preset, given)
        values.update({k: v for k, v in given.items() if k not in ("preset", "dtype")})
        self.device = torch.device(device)
        self.dtype = torch.float64 if dtype == "float64" else torch.float32
        problems: list[str] = []

        plan = _frequency_plan(values, given, preset, problems)
        design = _design(values, given, plan, problems)
        if problems:
            raise FilterParameterError(problems)
        self.plan: FrequencyPlan = plan
        self.design: np.ndarray = design
        order = design.shape[0] - 2
        self.non_resonating = sorted({int(k) for k in given.get("non_resonating", ())})
        designer_option_problems(values, given, plan.start_mhz, order, self.non_resonating, problems)
        if problems:
            raise FilterParameterError(problems)
        screw_model = _screws(values, given, design, problems)
        spec = _spec(values, plan, problems)
        if problems:
            raise FilterParameterError(problems)

        self.order = order
        self.screw_model = screw_model
        self.spec = spec
        self.values = values
        self.num_screws = screw_model.num_screws
        self.screw_names = list(screw_model.names)
        self.screw_low = torch.as_tensor(screw_model.low, dtype=self.dtype, device=self.device)
        self.screw_high = torch.as_tensor(screw_model.high, dtype=self.dtype, device=self.device)
        self.frequencies_mhz = plan.frequencies_mhz(self.dtype, self.device)
        self.lam = plan.lam(plan.frequencies_mhz()).to(self.dtype).to(self.device)
        q = values["q_unloaded"]
        if isinstance(q, list | tuple) or self.non_resonating:
            losses = per_resonator_losses(q, order, plan.fractional_bandwidth, self.non_resonating)
            self.loss: float | torch.Tensor = torch.as_tensor(losses, dtype=self.dtype, device=self.device)
        else:
            self.loss = resonator_loss(float(q), plan.fractional_bandwidth)
        self._non_resonating_mask = None
        if self.non_resonating:
            mask = torch.zeros(order, dtype=torch.bool, device=self.device)
            mask[[k - 1 for k in self.non_resonating]] = True
            self._non_resonating_mask = mask
        self.coupling_scale: torch.Tensor | None = None
        if given.get("dispersion_cutoff_mhz") is not None:
            scale = guide_coupling_scale(plan.frequencies_mhz(), plan.centre_mhz, float(given["dispersion_cutoff_mhz"]))
            self.coupling_scale = scale.to(self.dtype).to(self.device)
        if given.get("dispersion_slope") is not None:
            x = (plan.frequencies_mhz() - plan.centre_mhz) / plan.bandwidth_mhz
            self.coupling_scale = (1.0 + float(given["dispersion_slope"]) * x).to(self.dtype).to(self.device)
        self.spreads = {name: float(given.get(name) or 0.0)
                        for name in ("crosstalk_spread", "curvature_spread", "q_spread", "delay_spread_ns")}
        self._spread_basis = None
        if self.spreads["crosstalk_spread"] > 0 or self.spreads["curvature_spread"] > 0:
            self._spread_basis = spread_basis(screw_model, self.dtype, self.device)
        self.ideal_matrix = torch.as_tensor(design, dtype=self.dtype, device=self.device)
        self._basis = screw_basis(screw_model, self.dtype, self.device)
        self._check_nominal_unit()
        if check_corners is not False:
            self._check_corners()

    # -- FilterModel ---------------------------------------------------------------------------

    def units(self, seeds: torch.Tensor | list[int] | int) -> TensorDict:
        """Units with these ``(n,)`` int64 seeds, batch ``(n,)``: ``seed``, ``tuned_screws`` ``(n, m)``,
        ``sensitivity`` ``(n, m)``, ``coupling_error`` ``(n, N+2, N+2)``. Deterministic per seed."""
        from tensordict import TensorDict  # here, not at the top: diagnosis needs only unit_fields

        fields = self.unit_fields(seeds)
        return TensorDict(fields, batch_size=[fields["seed"].shape[0]], device=self.device)

    def unit_fields(self, seeds: torch.Tensor | list[int] | int) -> dict[str, torch.Tensor]:
        """``units`` as a plain dict of the same tensors (what ``matrix`` and ``tuned_screws`` read)."""
        v = self.values
        units = manufacture(
            torch.as_tensor(seeds, dtype=torch.int64).reshape(-1),
            self.design,
            self.screw_model,
            offset_spread=float(v["offset_spread"]),
            sensitivity_spread=float(v["sensitivity_spread"]),
            coupling_error=float(v["coupling_error"]),
            tuned_margin=float(v["tuned_margin"]),
            dtype=self.dtype,
            device=self.device,
        )
        spread = float(v.get("parasitic_coupling") or 0.0)
        if spread > 0:
            units["coupling_error"] = units["coupling_error"] + parasitic_couplings(
                units["seed"], self.design, spread, self.dtype, self.device
            )
        if any(value > 0 for value in self.spreads.values()):
            drawn = draw_spreads(units["seed"], self.num_screws, self.order, dtype=self.dtype, **self.spreads)
            for name, value in drawn.items():
                units[name] = value
        return units

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        """Sweep of each unit at ``(n, m)`` screw positions (a batch-1 ``units`` serves every row).

        Raises:
            NonFiniteResponseError: a state gave NaN or Inf, named by its screw positions.
        """
        screws = torch.as_tensor(screws, dtype=self.dtype, device=self.device)
        matrix = self.matrix(screws, units)
        if not bool(torch.isfinite(matrix.sum())):
            self._report_non_finite(screws, units, torch.isfinite(matrix).all(dim=(1, 2)))
        try:
            s = self._response(matrix, loss=self._unit_loss(units, matrix.shape[0]))
        except torch.linalg.LinAlgError:
            self._report_non_finite(screws, units, torch.zeros(screws.shape[0], dtype=torch.bool), "cannot be solved")
        # |S| <= 1 for a passive network, so these sums are finite exactly when every entry is.
        if not bool(torch.isfinite(s.s11.sum() + s.s21.sum() + s.s22.sum())):
            finite = torch.isfinite(torch.view_as_real(s.s11 + s.s21 + s.s22)).all(dim=-1).all(dim=-1)
            self._report_non_finite(screws, units, finite)
        if "delay_ns" in units.keys():
            delay = units["delay_ns"].expand(screws.shape[0], -1)
            return Sweep(self.frequencies_mhz, *apply_delay(s.s11, s.s21, s.s22, self.frequencies_mhz, delay))
        return Sweep(self.frequencies_mhz, s.s11, s.s21, s.s22)

    def tuned_screws(self, units: TensorDict) -> torch.Tensor:
        """``(n, m)`` the positions z* at which each unit's matrix is the design plus its coupling error."""
        return units["tuned_screws"].clone()

    # -- beyond the interface ------------------------------------------------------------------

    def matrix(self, screws: torch.Tensor, units: TensorDict) -> torch.Tensor:
        """``(n, N+2, N+2)`` coupling matrices of units at ``(n, m)`` screw positions."""
        screws = self.screw_positions(screws, "coupling-matrix")
        matrix = screw_matrix(screws, units, self.ideal_matrix, self._basis)
        if self._spread_basis is not None:
            matrix = matrix + spread_change(screws, units, self._spread_basis, matrix.shape[-1])
        return matrix

    def sweep(self, matrix: torch.Tensor) -> Sweep:
        """Sweep of explicit ``(n, N+2, N+2)`` matrices (the design itself: ``model.ideal_matrix[None]``)."""
        s = self._response(torch.as_tensor(matrix, dtype=self.dtype, device=self.device))
        return Sweep(self.frequencies_mhz, s.s11, s.s21, s.s22)

    def _unit_loss(self, units: TensorDict, n: int) -> torch.Tensor | None:
        """``(n, N)`` the units' resonator losses when ``q_spread`` draws them, else None (the model's)."""
        if "q_scale" not in units.keys():
            return None
        base = torch.as_tensor(self.loss, dtype=self.dtype, device=self.device).expand(self.order)
        return (base[None] / units["q_scale"].to(self.dtype)).expand(n, -1)

    def _response(self, matrix: torch.Tensor, lam: torch.Tensor | None = None, loss: torch.Tensor | None = None):
        """``response`` of ``(n, N+2, N+2)`` matrices with this model's loss (or ``loss`` ``(n, N)``), nodes and
        couplings."""
        lam = self.lam if lam is None else lam
        if loss is None:
            loss = self.loss if isinstance(self.loss, float) else self.loss.to(matrix).expand(matrix.shape[0], -1)
        scale = None if self.coupling_scale is None else self.coupling_scale.to(matrix)
        mask = None if self._non_resonating_mask is None else self._non_resonating_mask.to(matrix.device)
        return response(matrix, lam, loss, non_resonating=mask, coupling_scale=scale)

    def sample_screws(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(n, m)`` positions uniform within each screw's limits (the paper's random starts)."""
        u = torch.rand(n, self.num_screws, generator=generator, dtype=torch.float64)
        low, high = self.screw_low.double().cpu(), self.screw_high.double().cpu()
        return (low + u * (high - low)).to(self.dtype).to(self.device)

    def _check_nominal_unit(self) -> None:
        """A design whose perfectly tuned unit fails its own spec makes an unsolvable task."""
        nominal = self.sweep(self.ideal_matrix[None].double())
        margin = float(self.spec.margin_db(nominal)[0])
        if margin < 0:
            worst = float(self.spec.worst_return_loss_db(nominal)[0])
            raise FilterParameterError(
                [
                    f"filter.return_loss_db: even the perfectly tuned design misses the spec by {-margin:.2f} dB "
                    f"(its worst in-band return loss is {worst:.2f} dB against filter.return_loss_db = "
                    f"{self.spec.return_loss_db} dB; rejection/insertion-loss masks count too). Loosen the "
                    "spec, raise filter.design_return_loss_db or filter.q_unloaded, or move the masks"
                ]
            )

    def corner_return_loss_db(self, sensitivity: float | None = None) -> tuple[float, float]:
        """Worst in-band return loss (dB) of the nominal unit with every screw at its low limit,
        and with every screw at its high limit; at another resonator ``sensitivity`` if given."""
        low, high = self._corner_return_loss_db(sensitivity, 0.0)
        return low, high

    def corner_spread_return_loss_db(
        self, sensitivity: float | None = None, sigmas: float = CORNER_SPREAD_SIGMAS
    ) -> tuple[float, float]:
        """Worst in-band return loss (dB) at the low and the high corner of the unit ``sigmas``
        standard deviations of the manufacturing spread out in the direction that most un-detunes
        that corner (its tuned positions nearer the corner, its screws biting less).

        The corner's return loss is nearly linear in the unit's standardised draws ``x`` (tuned
        positions ``z* = offset_spread * x``, log sensitivities ``sensitivity_spread * x``): with
        gradient ``g`` (forward differences), a unit's corner has standard deviation ``|g|`` over
        units, and the point ``x = sigmas * g / |g|`` (tuned positions kept inside ``tuned_margin``)
        is the most likely unit at which it reaches ``sigmas`` of them. With no spread this is the
        nominal unit (``corner_return_loss_db``).
        """
        low, high = self._corner_return_loss_db(sensitivity, sigmas)
        return low, high

    def _corner_return_loss_db(self, sensitivity: float | None, sigmas: float) -> tuple[float, float]:
        model = self.screw_model
        if sensitivity is not None:
            values = {**self.values, "sensitivity": sensitivity}
            model = _screws(values, {}, self.design, [])
        v = self.values
        m = model.num_screws
        middle = 0.5 * (model.low + model.high)
        tuned_low = np.minimum(model.low + float(v["tuned_margin"]), middle)
        tuned_high = np.maximum(model.high - float(v["tuned_margin"]), middle)
        nominal_tuned = np.clip(np.zeros(m), tuned_low, tuned_high)
        spreads = np.concatenate((np.full(m, float(v["offset_spread"])), np.full(m, float(v["sensitivity_spread"]))))
        basis = screw_basis(model, torch.float64, torch.device("cpu"))
        frequencies = self.plan.frequencies_mhz()
        lam = self.plan.lam(frequencies)

        def corner_rl(corner: np.ndarray, draws: np.ndarray) -> np.ndarray:
            """``(k,)`` corner return loss of the units at ``(k, 2m)`` standardised draws."""
            shift = draws * spreads
            tuned = np.clip(nominal_tuned + shift[:, :m], tuned_low, tuned_high)
            units = {  # the three keys screw_matrix reads (a plain dict: no tensordict import at validation)
                "tuned_screws": torch.as_tensor(tuned),
                "sensitivity": torch.as_tensor(np.exp(shift[:, m:])),
                "coupling_error": torch.zeros(len(draws), *self.design.shape, dtype=torch.float64),
            }
            screws = torch.as_tensor(np.broadcast_to(corner, (len(draws), m)).copy())
            s = self._response(screw_matrix(screws, units, torch.as_tensor(self.design), basis), lam)
            return self.spec.worst_return_loss_db(Sweep(frequencies, s.s11, s.s21, s.s22)).numpy()

        result = []
        for corner in (model.low, model.high):
            if sigmas == 0.0 or not spreads.any():
                result.append(float(corner_rl(corner, np.zeros((1, 2 * m)))[0]))
                continue
            step = 0.25
            probes = np.concatenate((np.zeros((1, 2 * m)), step * np.eye(2 * m)))
            rl = corner_rl(corner, probes)
            gradient = (rl[1:] - rl[0]) / step * (spreads > 0)
            norm = float(np.linalg.norm(gradient))
            draws = np.zeros((1, 2 * m)) if norm == 0.0 else sigmas * gradient[None] / norm
            result.append(float(max(corner_rl(corner, draws)[0], rl[0])))
        return result[0], result[1]

    def _check_corners(self) -> None:
        """Screws that cannot detune the filter make a corner of the screw box a near-tuned trap.

        Checked at the nominal unit and at ``CORNER_SPREAD_SIGMAS`` of the manufacturing spread
        (``corner_spread_return_loss_db``), so the corners hold over the units, not only the nominal.
        """
        low, high = self.corner_spread_return_loss_db()
        if max(low, high) <= CORNER_RETURN_LOSS_DB:
            return
        which = "low (all screws at their low limit)" if low > high else "high (all screws at their high limit)"
        if self.values.get("screw_derivatives") is not None:
            raise FilterParameterError([
                f"filter.screw_derivatives: the identified screws leave units near-tuned at the {which} corner of the "
                f"screw travel (worst in-band return loss {max(low, high):.2f} dB for a unit {CORNER_SPREAD_SIGMAS:g} "
                f"standard deviations out, {max(self.corner_return_loss_db()):.2f} dB for the nominal unit; at most "
                f"{CORNER_RETURN_LOSS_DB:g} dB is valid): the screw law measured around one position does not hold over "
                "the whole travel. Narrow filter.screw_limits to the range identified, or lower filter.offset_spread / "
                "filter.sensitivity_spread"])
        sensitivity = float(self.values["sensitivity"])

        def holds(value: float) -> bool:
            return max(self.corner_spread_return_loss_db(value)) <= CORNER_RETURN_LOSS_DB

        # The corner return loss of the 2-sigma unit is not monotonic in the sensitivity (the unit's
        # direction changes with it): scan up coarsely, then in 1 % steps, and print only a value
        # (rounded up to 3 digits) that was itself checked.
        needed = None
        for factor in 1.25 ** np.arange(1, 32):
            if holds(sensitivity * factor):
                value = sensitivity * factor / 1.25
                while value < sensitivity * factor * 1.3:
                    value *= 1.01
                    scale = 10.0 ** (math.floor(math.log10(value)) - 2)
                    rounded = math.ceil(value / scale - 1e-9) * scale
                    if holds(rounded):
                        needed = rounded
                        break
                break
        valid = (
            f"with these screw limits, leakage, nonlinearity and spreads the valid range is sensitivity >= {needed:.3g}"
            if needed is not None
            else "no sensitivity up to 800 times this one does it; lower filter.leakage or filter.nonlinearity"
        )
        nominal = max(self.corner_return_loss_db())
        raise FilterParameterError(
            [
                f"filter.sensitivity: {sensitivity:g} leaves units near-tuned at the {which} corner of the screw "
                f"travel: worst in-band return loss {max(low, high):.2f} dB for a unit {CORNER_SPREAD_SIGMAS:g} standard "
                f"deviations out in filter.offset_spread / filter.sensitivity_spread ({nominal:.2f} dB for the nominal "
                f"unit), but a screw set pushed to one end must leave the filter far out of tune "
                f"(<= {CORNER_RETURN_LOSS_DB:g} dB); {valid}, or lower filter.offset_spread / "
                "filter.sensitivity_spread, or widen filter.screw_limit / filter.screw_limits"
            ]
        )

    def _report_non_finite(self, screws, units, finite: torch.Tensor, what: str = "is NaN or Inf") -> None:
        rows = (~finite).nonzero().flatten().tolist() or list(range(screws.shape[0]))
        first = rows[0]
        positions = ", ".join(f"{name}={value:.6g}" for name, value in zip(self.screw_names, screws[first].tolist()))
        seed = "?"
        if "seed" in units.keys():
            seed = units["seed"][first if units.batch_size[0] > 1 else 0].item()
        raise NonFiniteResponseError(
            f"filter (coupling-matrix): the response of {len(rows)} of {screws.shape[0]} states {what}; "
            f"the first is row {first} (unit seed {seed}) at screws {positions}. Screw positions must be finite; "
            "a finite state giving this is a bug in the filter model"
        )



def _frequency_plan(values, given, preset, problems) -> FrequencyPlan | None:
    """The passband and sweep of the table (``tunekit.filters.params.plan_sweep`` checks them, as
    validation does), or None after a problem."""
    sweep = plan_sweep(values, given, preset, problems)
    if sweep is None:
        return None
    f1, f2, start, stop = sweep
    return FrequencyPlan(f1, f2, start, stop, int(values["num_points"]))


def _design(values, given, plan: FrequencyPlan, problems) -> np.ndarray | None:
    """The design matrix: the table's, or synthesised (``tunekit.filters.params.design_order`` checks
    the order, the zeros and the spec against the design, as validation does); None after a problem."""
    sweep = None if plan is None else (plan.f1_mhz, plan.f2_mhz, plan.start_mhz, plan.stop_mhz)
    order = design_order(values, given, sweep, problems)
    if order is None:
        return None
    if values["matrix"] is not None:
        return np.asarray(values["matrix"], dtype=float)
    zeros_mhz = [float(z) for z in values["transmission_zeros_mhz"] or ()]
    try:
        return generalised_chebyshev_matrix(order, float(values["design_return_loss_db"]), [plan.lam(z) for z in zeros_mhz])
    except (ValueError, np.linalg.LinAlgError) as exc:
        problems.append(f"filter.transmission_zeros_mhz: synthesis failed for zeros {zeros_mhz} MHz ({exc})")
        return None


def _screws(values, given, design: np.ndarray, problems):
    coupling = bool(values["coupling_screws"])
    ports = 2 if given.get("port_coupling_screws") else 0
    count, wrong = screw_count_problems(values, given, design.shape[0] - 2, len(inner_couplings(design)))
    problems.extend(wrong)
    if problems:
        return None
    limits = values["screw_limits"]
    if limits is None:
        limits = [(-float(values["screw_limit"]), float(values["screw_limit"]))] * count
    low = np.array([float(lo) for lo, _ in limits])
    high = np.array([float(hi) for _, hi in limits])
    identified = values.get("screw_derivatives") is not None
    turned_back = [] if identified else monotonic_problems(float(values["nonlinearity"]), low, high)
    if turned_back:
        problems.extend(turned_back)
        return None
    limits = [(float(lo), float(hi)) for lo, hi in limits]
    model = build_screw_model(
        design,
        coupling_screws=coupling,
        sensitivity=float(values["sensitivity"]),
        leakage=float(values["leakage"]),
        coupling_sensitivity=float(values["coupling_sensitivity"]),
        loading=float(values["loading"]),
        nonlinearity=float(values["nonlinearity"]),
        limits=limits[: count - ports],
    )
    if ports:
        model = add_port_coupling_screws(
            model, design, coupling_sensitivity=float(values["coupling_sensitivity"]), loading=float(values["loading"]),
            nonlinearity=float(values["nonlinearity"]), limits=limits[count - ports :],
        )
    if given.get("non_resonating"):
        model = name_non_resonating_screws(model, [int(k) for k in given["non_resonating"]])
    if identified:
        size = design.shape[0]
        for name in ("screw_derivatives", "screw_curvatures"):
            if values.get(name) is not None:
                problems.extend(shape_problems(name, values[name], count, size, model.names))
        if problems:
            return None
        model = identified_screw_model(model, values["screw_derivatives"], values.get("screw_curvatures"),
                                       float(values["nonlinearity"]))
        problems.extend(identified_monotonic_problems(model))
        if problems:
            return None
    return model


def _spec(values, plan: FrequencyPlan, problems):
    masks = [tuple(float(x) for x in mask) for mask in values["rejection_masks"] or ()]
    for i, (start, stop, _) in enumerate(masks):
        if stop <= plan.start_mhz or start >= plan.stop_mhz:
            problems.append(
                f"filter.rejection_masks[{i}]: {start:g}-{stop:g} MHz lies outside the sweep "
                f"{plan.start_mhz:g}-{plan.stop_mhz:g} MHz; widen filter.span_mhz or move the mask"
            )
        elif start < plan.f2_mhz and stop > plan.f1_mhz:
            problems.append(
                f"filter.rejection_masks[{i}]: {start:g}-{stop:g} MHz overlaps the passband "
                f"{plan.f1_mhz:g}-{plan.f2_mhz:g} MHz; a rejection mask belongs in a stop band"
            )
    if problems:
        return None
    return plan.spec(float(values["return_loss_db"]), values["insertion_loss_db"], masks)
