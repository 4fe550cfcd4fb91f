"""The filter models' recipe parameters, importable without torch.

One ``ComponentParams`` model per filter model (``[filter] kind = "..."`` and its keys); each filter
class takes these fields as keyword parameters (its ``Params``) and ``tunekit.filters`` registers the
class lazily with its model, so ``tunekit list filter``, ``tunekit schema`` and ``tunekit validate
--no-build`` read them without importing torch. A default lives here and nowhere else.

Preset values. A ``coupling-matrix`` or ``combline`` parameter whose default is ``None`` takes the
preset's value (``tunekit.filters.presets``): ``None`` stays the recipe-level default (a preset must
keep overriding it, and saved run folders compare filter tables ignoring None keys), and the values
it stands for are declared beside it, in the field's ``json_schema_extra`` under ``preset_values``:
``{"generic": GENERIC's value, "<preset>": the value where a preset changes it, "<preset> with
<option>": an ``OPTION_VALUES`` entry}``. ``tunekit list filter NAME`` and ``tunekit schema`` show it.

Checks. ``check_params`` of a model does what the tables alone tell (how parameters fit together:
a passband given twice, a spec above the design's return loss, a screw count that does not match
the design); what needs the physics (the perfectly tuned design missing its spec, the corners of the
screw travel near-tuned, a combline that cannot be synthesised) is checked where the model is built,
by its constructor, which raises its ``FilterParameterProblems``: ``tunekit validate`` builds the
filter and reports it, ``tunekit validate --no-build`` does not.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import pydantic
from pydantic import AfterValidator, ConfigDict, Field

from tunekit.errors import unknown_name_message
from tunekit.filters.presets import (
    COMBLINE_GENERIC,
    COMBLINE_PRESETS,
    GENERIC,
    OPTION_VALUES,
    PRESETS,
    combline_values,
    preset_values,
)
from tunekit.limits import MAX_SWEEP_POINTS
from tunekit.registry import ComponentParams

PRESET_VALUES = "preset_values"
"""The ``json_schema_extra`` key of the values a ``None`` default stands for (module docstring)."""


# -- preset values ------------------------------------------------------------------------------


def _matrix_preset_values(key: str) -> dict[str, Any]:
    """``{"generic": ..., preset: value, ...}`` of a coupling-matrix parameter (presets that change it only)."""
    generic = GENERIC[key]
    shown: dict[str, Any] = {"generic": generic}
    for name, values in PRESETS.items():
        if key in values and values[key] != generic:
            shown[name] = values[key]
    for name, options in OPTION_VALUES.items():
        for option, extra in options.items():
            if key in extra:
                shown[f"{name} with {option}"] = extra[key]
    return shown


def _combline_preset_values(key: str) -> dict[str, Any]:
    """The same for a combline parameter: COMBLINE_GENERIC's value (if it has one) and each preset's."""
    shown: dict[str, Any] = {}
    generic = COMBLINE_GENERIC.get(key)
    if generic is not None:
        shown["generic"] = generic
    for name in COMBLINE_PRESETS:
        value = combline_values(name)[key]
        if generic is None or value != generic:
            shown[name] = value
    return shown


def _json_ready(values: dict[str, Any]) -> dict[str, Any]:
    """Tuples as lists, so the JSON schema and ``tunekit list --json`` show what a recipe writes."""

    def plain(value):
        return [plain(v) for v in value] if isinstance(value, list | tuple) else value

    return {name: plain(value) for name, value in values.items()}


def preset_default(key: str) -> Any:
    """The default of a coupling-matrix field that takes the preset's value: ``None``, with what it stands for."""
    return Field(None, json_schema_extra={PRESET_VALUES: _json_ready(_matrix_preset_values(key))})


def combline_default(key: str) -> Any:
    """The default of a combline field that takes the preset's value: ``None``, with what it stands for."""
    return Field(None, json_schema_extra={PRESET_VALUES: _json_ready(_combline_preset_values(key))})


def keyword_values(model: type[pydantic.BaseModel], given: dict[str, Any], where: str) -> dict[str, Any]:
    """``given`` with ``model``'s defaults for what it leaves out, not validated (a constructor's keywords);
    an unknown or missing keyword is a ``TypeError``, as for an explicit signature."""
    unknown = [k for k in given if k not in model.model_fields]
    if unknown:
        raise TypeError(f"{where}() got an unexpected keyword argument {unknown[0]!r}")
    values = {}
    for name, field in model.model_fields.items():
        if name in given:
            values[name] = given[name]
        elif field.is_required():
            raise TypeError(f"{where}() missing required keyword argument: {name!r}")
        else:
            values[name] = field.get_default(call_default_factory=True)
    return values


# -- field checks: these run in recipe validation, before anything is built ---------------------


def _check_preset(name: str | None) -> str | None:
    if name is not None and name != "none" and name not in PRESETS:
        raise ValueError(unknown_name_message("preset", name, [*PRESETS, "none"]))
    return name


def _check_matrix(matrix: list[list[float]] | None) -> list[list[float]] | None:
    if matrix is not None:
        from tunekit.filters.synthesis import matrix_problems  # numpy, only when a matrix is given

        problems = matrix_problems(matrix)
        if problems:
            raise ValueError("; ".join(problems))
    return matrix


def _check_band(band: tuple[float, float] | None) -> tuple[float, float] | None:
    if band is not None and not band[1] > band[0]:
        raise ValueError(f"the upper edge must exceed the lower one, got [{band[0]}, {band[1]}] MHz")
    return band


def _check_masks(masks: list[tuple[float, float, float]] | None):
    for i, (start, stop, level) in enumerate(masks or ()):
        if not stop > start:
            raise ValueError(f"mask {i}: stop {stop} MHz must exceed start {start} MHz ([start_mhz, stop_mhz, rejection_db])")
        if not level > 0:
            raise ValueError(f"mask {i}: rejection {level} dB must be > 0 ([start_mhz, stop_mhz, rejection_db])")
    return masks


def _check_limits(limits: list[tuple[float, float]] | None):
    for i, (low, high) in enumerate(limits or ()):
        if not high > low:
            raise ValueError(f"screw {i}: the upper limit {high} must exceed the lower {low} ([low, high] per screw)")
    return limits


def _check_q(q: float | list[float]) -> float | list[float]:
    values = q if isinstance(q, list) else [q]
    if not values or not all(v > 0 for v in values):  # NaN compares false
        raise ValueError("every unloaded Q must be greater than 0 (inf: lossless); give one number or one per resonator")
    return q


def _check_combline_preset(name: str) -> str:
    if name not in COMBLINE_PRESETS:
        raise ValueError(unknown_name_message("combline preset", name, COMBLINE_PRESETS))
    return name


def _check_combline_q(q: float) -> float:
    if not q > 0:  # NaN compares false
        raise ValueError("the unloaded Q must be greater than 0 (inf: lossless)")
    return q


PositiveMHz = Annotated[float, Field(gt=0, allow_inf_nan=False)]
QFactor = Annotated[float, Field(allow_inf_nan=True)]  # inf: lossless; NaN is refused by _check_q
Band = Annotated[tuple[PositiveMHz, PositiveMHz], AfterValidator(_check_band)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Spread = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class BenchEffects(pydantic.BaseModel):
    """What a bench adds; every effect is off at its default (0)."""

    # The ``[filter.bench]`` table, declared here without torch; ``tunekit.filters.bench`` applies it.
    model_config = ConfigDict(extra="forbid", frozen=True)

    backlash: float = Field(0.0, ge=0, allow_inf_nan=False, description="lost travel when a screw reverses, screw units")
    hysteresis: float = Field(
        0.0, ge=0, allow_inf_nan=False,
        description="a screw acts this far behind its position, on the side it came from, screw units",
    )
    positioning_error: float = Field(
        0.0, ge=0, allow_inf_nan=False, description="std of where a moved screw ends, screw units (redrawn per move)"
    )
    drift_mhz: float = Field(
        0.0, ge=0, allow_inf_nan=False, description="std of the response's frequency random walk per measurement, MHz"
    )
    noise_db: float = Field(0.0, ge=0, le=10, allow_inf_nan=False, description="std of the trace magnitude noise, dB")
    noise_deg: float = Field(0.0, ge=0, le=180, allow_inf_nan=False, description="std of the trace phase noise, degrees")
    port_phase_deg: tuple[float, float] = Field(
        (0.0, 0.0), description="phase loading [theta1, theta2] of ports 1 and 2, degrees"
    )
    cable_delay_ns: tuple[float, float] = Field(
        (0.0, 0.0), description="reference-plane delay [tau1, tau2] of ports 1 and 2, ns"
    )

    @pydantic.field_validator("port_phase_deg", "cable_delay_ns")
    @classmethod
    def _finite(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not all(math.isfinite(v) for v in value):
            raise ValueError(f"must be two finite numbers [port 1, port 2], got {list(value)}")
        return value

    @property
    def loads_phase(self) -> bool:
        """Whether the fixture turns the trace's phase (port phase loading or cable delay; |S| unchanged)."""
        return any(v != 0 for v in (*self.port_phase_deg, *self.cable_delay_ns))

    @property
    def enabled(self) -> bool:
        """Whether any effect is on (an all-zero bench is the plain simulator)."""
        scalars = (self.backlash, self.hysteresis, self.positioning_error, self.drift_mhz, self.noise_db, self.noise_deg)
        return any(v != 0 for v in (*scalars, *self.port_phase_deg, *self.cable_delay_ns))


def _fields(model: pydantic.BaseModel) -> dict[str, Any]:
    return {name: getattr(model, name) for name in type(model).model_fields}


# -- the models -----------------------------------------------------------------------------------


class CouplingMatrixParams(ComponentParams):
    """Parameters of ``coupling-matrix`` (``tunekit.filters.coupling_matrix.CouplingMatrixFilter``).

    Every parameter left ``None`` takes the preset's value (``preset_values`` of the field).
    """

    preset: Annotated[Annotated[str | None, AfterValidator(_check_preset)], Field(description=(
        "named design: paper-4, easy-2, chebyshev-6, folded-4-2, folded-6-2, chebyshev-8 or cavity-12 (see "
        "``tunekit.filters.presets``); \"none\" builds from the parameters given alone"))] = "paper-4"
    order: Annotated[Annotated[int, Field(ge=1, le=32)] | None, Field(description="number of resonators N")] = preset_default("order")
    design_return_loss_db: Annotated[Annotated[float, Field(gt=0, lt=100)] | None, Field(description=(
        "return loss the matrix is synthesised for, dB (above the spec's, so a tuned unit has margin)"))] = preset_default("design_return_loss_db")
    return_loss_db: Annotated[Annotated[float, Field(gt=0, lt=100)] | None, Field(description=(
        "spec: S11 <= -return_loss_db over the passband, dB"))] = preset_default("return_loss_db")
    insertion_loss_db: Annotated[Annotated[float, Field(gt=0)] | None, Field(description=(
        "spec: |S21| >= -insertion_loss_db over the passband, dB; none for no mask"))] = preset_default("insertion_loss_db")
    rejection_masks: Annotated[Annotated[list[tuple[PositiveMHz, PositiveMHz, float]], AfterValidator(_check_masks)] | None, Field(description=(
        "spec: stop bands ``[start_mhz, stop_mhz, rejection_db]`` where |S21| must stay at or below -rejection_db"))] = preset_default("rejection_masks")
    centre_mhz: Annotated[PositiveMHz | None, Field(description=(
        "geometric centre frequency f0 = sqrt(f1 f2) of the passband, MHz"))] = preset_default("centre_mhz")
    bandwidth_mhz: Annotated[PositiveMHz | None, Field(description="passband width f2 - f1, MHz")] = preset_default("bandwidth_mhz")
    passband_mhz: Annotated[Band | None, Field(description=(
        "passband edges ``[f1, f2]``, MHz (instead of centre_mhz and bandwidth_mhz)"))] = preset_default("passband_mhz")
    span_mhz: Annotated[PositiveMHz | None, Field(description=(
        "width of the VNA sweep, centred on the passband, MHz (default twice the bandwidth)"))] = preset_default("span_mhz")
    num_points: Annotated[Annotated[int, Field(ge=2, le=MAX_SWEEP_POINTS)] | None, Field(description=(
        "points of the sweep"))] = preset_default("num_points")
    q_unloaded: Annotated[Annotated[QFactor | list[QFactor], AfterValidator(_check_q)] | None, Field(description=(
        "unloaded quality factor of every resonator (inf: lossless), or a list of N, one per resonator (the "
        "response then takes its complex-eigendecomposition path)"))] = preset_default("q_unloaded")
    transmission_zeros_mhz: Annotated[list[PositiveMHz] | None, Field(description=(
        "finite transmission zeros, MHz, outside the passband, at most order - 1"))] = preset_default("transmission_zeros_mhz")
    matrix: Annotated[Annotated[list[list[float]], AfterValidator(_check_matrix)] | None, Field(description=(
        "explicit (N+2) x (N+2) symmetric coupling matrix, rows S, 1..N, L, normalised to the passband (replaces "
        "the synthesis)"))] = preset_default("matrix")
    coupling_screws: Annotated[bool | None, Field(description=(
        "also put a screw on every coupling between two resonators"))] = preset_default("coupling_screws")
    num_screws: Annotated[Annotated[int, Field(ge=1)] | None, Field(description=(
        "expected number of screws; a check against the design, none to skip it"))] = preset_default("num_screws")
    screw_limit: Annotated[Annotated[float, Field(gt=0, allow_inf_nan=False)] | None, Field(description=(
        "every screw moves within [-screw_limit, +screw_limit], normalised screw units"))] = preset_default("screw_limit")
    screw_limits: Annotated[Annotated[list[tuple[float, float]], AfterValidator(_check_limits)] | None, Field(description=(
        "per-screw ``[low, high]`` limits, normalised units (replaces screw_limit)"))] = preset_default("screw_limits")
    sensitivity: Annotated[Annotated[float, Field(gt=0, allow_inf_nan=False)] | None, Field(description=(
        "resonator screw: change of M[k,k] per screw unit (normalised frequency; the passband is 2 wide)"))] = preset_default("sensitivity")
    leakage: Annotated[Annotated[float, Field(ge=0, le=1)] | None, Field(description=(
        "resonator screw: change of each adjacent coupling, as a fraction of its M[k,k] change"))] = preset_default("leakage")
    coupling_sensitivity: Annotated[Annotated[float, Field(gt=0, allow_inf_nan=False)] | None, Field(description=(
        "coupling screw: change of its coupling per screw unit"))] = preset_default("coupling_sensitivity")
    loading: Annotated[Annotated[float, Field(ge=0, le=2)] | None, Field(description=(
        "coupling screw: change of M[i,i] and M[j,j], as a fraction of its coupling change"))] = preset_default("loading")
    nonlinearity: Annotated[Annotated[float, Field(ge=-1, le=1)] | None, Field(description=(
        "depth law of every screw: at position z it bites (1 + nonlinearity * z) times as hard as at z = 0 "
        "(deeper harder for > 0); refused unless that stays positive over the travel, so every screw is monotonic"
        " (|nonlinearity| < 1/3 on [-3, 3])"))] = preset_default("nonlinearity")
    offset_spread: Annotated[Annotated[float, Field(ge=0, allow_inf_nan=False)] | None, Field(description=(
        "manufacturing: standard deviation of the tuned positions z*, screw units"))] = preset_default("offset_spread")
    sensitivity_spread: Annotated[Annotated[float, Field(ge=0, le=2)] | None, Field(description=(
        "manufacturing: log-normal spread of each screw's sensitivity (0.1 = 10 %)"))] = preset_default("sensitivity_spread")
    coupling_error: Annotated[Annotated[float, Field(ge=0, le=1)] | None, Field(description=(
        "manufacturing: relative standard deviation of every coupling of the design"))] = preset_default("coupling_error")
    tuned_margin: Annotated[Annotated[float, Field(ge=0, allow_inf_nan=False)] | None, Field(description=(
        "tuned positions z* stay at least this far inside the screw limits, screw units"))] = preset_default("tuned_margin")
    non_resonating: Annotated[list[Annotated[int, Field(ge=1)]] | None, Field(description=(
        "1-based nodes of an explicit ``matrix`` that are non-resonating (``W[k,k] = 0``: M[k,k] is a "
        "frequency-independent reactance; its screw, ``N{k}``, moves that reactance)"))] = None
    port_coupling_screws: Annotated[bool | None, Field(description=(
        "also put a screw on the input and output couplings M[S,1] and M[N,L] (``CS-1``, ``CN-L``, after the "
        "others; coupling_sensitivity and loading as coupling screws)"))] = None
    parasitic_coupling: Annotated[Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None, Field(description=(
        "manufacturing: standard deviation of the seeded couplings each unit has between resonators the design "
        "leaves uncoupled, normalised coupling units (0: none)"))] = None
    dispersion_cutoff_mhz: Annotated[PositiveMHz | None, Field(description=(
        "waveguide dispersion: cutoff of the guide's dominant mode, MHz, below the sweep; every coupling then "
        "scales as ``sqrt(f^2 - fc^2) / sqrt(f0^2 - fc^2)`` (inductive irises, ``tunekit.filters.designer``). "
        "None: frequency-independent couplings"))] = None
    dispersion_slope: Annotated[Annotated[float, Field(ge=-5, le=5, allow_inf_nan=False)] | None, Field(description=(
        "dispersion as identified (``tunekit identify``): every coupling scales as ``1 + dispersion_slope * (f - f0) / "
        "BW`` across the sweep, the extraction's linear form; instead of dispersion_cutoff_mhz. None: "
        "frequency-independent couplings"))] = None
    screw_derivatives: Annotated[list[list[list[float]]] | None, Field(description=(
        "identified screw model (a twin, ``tunekit identify``): one (N+2) x (N+2) symmetric matrix per screw, in "
        "screw order, its matrix change per screw unit at z = 0 on every entry it touches (cross-talk, loading); "
        "replaces sensitivity, leakage, coupling_sensitivity and loading (``tunekit.filters.identified``)"))] = None
    screw_curvatures: Annotated[list[list[list[float]]] | None, Field(description=(
        "identified depth law: one (N+2) x (N+2) symmetric matrix per screw, the change of its rate per screw "
        "unit (screw k moves the matrix at D_k + Q_k z); default nonlinearity times screw_derivatives"))] = None
    crosstalk_spread: Annotated[Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)] | None, Field(description=(
        "manufacturing / domain randomisation: log-normal spread of each unit's off-target screw effects (cross-talk, "
        "leakage, loading), one draw per screw (0: none)"))] = None
    curvature_spread: Annotated[Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)] | None, Field(description=(
        "manufacturing / domain randomisation: log-normal spread of each unit's screw curvature (the depth law), one "
        "draw per screw (0: none)"))] = None
    q_spread: Annotated[Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)] | None, Field(description=(
        "manufacturing / domain randomisation: log-normal spread of each unit's unloaded Q, one draw per resonator "
        "(0: none)"))] = None
    delay_spread_ns: Annotated[Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] | None, Field(description=(
        "domain randomisation: standard deviation of each unit's residual one-way port delay after calibration, "
        "ns, one draw per port (0: none)"))] = None
    bench: Annotated[BenchEffects | None, Field(description=(
        "what a measurement bench adds (``[filter.bench]``: backlash, hysteresis, positioning_error, drift_mhz, "
        "noise_db, noise_deg, port_phase_deg, cable_delay_ns; see ``tunekit.filters.bench``); none (the default) "
        "is the plain simulator"))] = None
    check_corners: Annotated[bool | None, Field(description=(
        "refuse a screw model whose travel corners (every screw at one end) leave a unit near-tuned (at most 3 dB "
        "is valid): a trap for training. None (the default) or true: checked; false for units that are only "
        "evaluated from starts near z*, such as a robustness sweep over mismatched physics"))] = None
    dtype: Annotated[Literal["float32", "float64"], Field(description=(
        "torch dtype of every tensor the model returns"))] = "float32"

    @classmethod
    def check_params(cls, params: CouplingMatrixParams) -> list[str]:
        """Problems between parameters that the table alone shows (``coupling_matrix_table_problems``);
        the physics checks (a spec the tuned design misses, near-tuned corners) run when it is built."""
        return coupling_matrix_table_problems(_fields(params))


def _linspace(start: float, stop: float, steps: int) -> list[float]:
    """``torch.linspace(start, stop, steps, dtype=float64)`` point for point (halves from each end)."""
    if steps == 1:
        return [start]
    step = (stop - start) / (steps - 1)
    half = steps // 2
    return [start + step * i if i < half else stop - step * (steps - i - 1) for i in range(steps)]


def plan_sweep(values, given, preset, problems) -> tuple[float, float, float, float] | None:
    """``(f1, f2, start, stop)`` MHz of the passband and the sweep the table asks for (the passband
    given exactly, or from the centre and bandwidth; the sweep centred on it), or None after a problem."""
    span, points = values["span_mhz"], int(values["num_points"])
    edges = None
    if "passband_mhz" in given:
        if "centre_mhz" in given or "bandwidth_mhz" in given:
            problems.append("filter.passband_mhz: give either passband_mhz or centre_mhz and bandwidth_mhz, not both")
            return None
        f1, f2 = (float(x) for x in given["passband_mhz"])
        centre, bandwidth = math.sqrt(f1 * f2), f2 - f1
        edges = (f1, f2)
    else:
        base = preset_values(preset)
        if base["passband_mhz"] is not None:
            f1, f2 = base["passband_mhz"]
            centre, bandwidth = math.sqrt(f1 * f2), f2 - f1
        else:
            centre, bandwidth = base["centre_mhz"], base["bandwidth_mhz"]
        if base["passband_mhz"] is not None and "centre_mhz" not in given and "bandwidth_mhz" not in given:
            edges = (float(f1), float(f2))
        centre = given.get("centre_mhz", centre)
        bandwidth = given.get("bandwidth_mhz", bandwidth)
        missing = [k for k, v in (("centre_mhz", centre), ("bandwidth_mhz", bandwidth)) if v is None]
        if missing:
            problems.append(
                f"filter.{missing[0]}: required without a preset; give passband_mhz = [f1, f2] or both "
                "centre_mhz and bandwidth_mhz (MHz)"
            )
            return None
    span = 2.0 * bandwidth if span is None else float(span)
    if edges is None:  # FrequencyPlan.from_centre
        bandwidth, centre = float(bandwidth), float(centre)
        f1 = -bandwidth / 2 + math.sqrt(bandwidth**2 / 4 + centre**2)
        edges = (f1, f1 + bandwidth)
    f1, f2 = edges
    mid = 0.5 * (f1 + f2)
    start, stop = mid - span / 2, mid + span / 2
    if span < bandwidth:
        problems.append(
            f"filter.span_mhz: a {span:g} MHz sweep does not cover the {bandwidth:g} MHz passband; "
            f"give span_mhz >= {bandwidth:g} (twice the bandwidth shows the skirts)"
        )
        return None
    inband = sum(1 for f in _linspace(start, stop, points) if f1 <= f <= f2)
    if inband < 2:
        problems.append(f"filter.num_points: {points} points leave fewer than 2 inside the passband; give more")
        return None
    return f1, f2, start, stop


def _lam(f1: float, f2: float, f: float) -> float:
    f0 = math.sqrt(f1 * f2)
    return (f0 / (f2 - f1)) * (f / f0 - f0 / f)


def design_order(values, given, sweep, problems) -> int | None:
    """The order of the design after the table's checks of the matrix or of the synthesis it asks for
    (order, transmission zeros, the spec against the design return loss); None after a problem."""
    if values["matrix"] is not None:
        size = len(values["matrix"])
        if "order" in given and size != given["order"] + 2:
            problems.append(
                f"filter.matrix: {size} x {size} does not fit filter.order = {given['order']}; "
                f"an order-{given['order']} matrix is {given['order'] + 2} x {given['order'] + 2} (rows S, 1..N, L)"
            )
            return None
        if "transmission_zeros_mhz" in given:
            problems.append("filter.transmission_zeros_mhz: not used with filter.matrix (the matrix fixes the zeros); drop one")
            return None
        return size - 2
    order = values["order"]
    if order is None:
        problems.append("filter.order: required without a preset (number of resonators), or give filter.matrix")
        return None
    if sweep is None:
        return None
    f1, f2 = sweep[0], sweep[1]
    zeros_mhz = [float(z) for z in values["transmission_zeros_mhz"] or ()]
    ok = True
    for z in zeros_mhz:
        if f1 <= z <= f2:
            problems.append(
                f"filter.transmission_zeros_mhz: {z:g} MHz lies inside the passband {f1:g}-{f2:g} MHz; "
                "transmission zeros must lie outside it"
            )
            ok = False
    if len(zeros_mhz) > order - 1:
        problems.append(
            f"filter.transmission_zeros_mhz: {len(zeros_mhz)} zeros for order {order}; an order-{order} filter "
            f"takes at most {order - 1}"
        )
        ok = False
    if len(set(zeros_mhz)) != len(zeros_mhz):
        problems.append("filter.transmission_zeros_mhz: the zeros must be distinct")
        ok = False
    rl_design, rl_spec = float(values["design_return_loss_db"]), float(values["return_loss_db"])
    if rl_spec > rl_design:
        problems.append(
            f"filter.return_loss_db: the spec asks {rl_spec:g} dB but the design is synthesised for "
            f"filter.design_return_loss_db = {rl_design:g} dB; a tuned unit could never pass. Give "
            "design_return_loss_db >= return_loss_db (a few dB more leaves a tuning basin)"
        )
        ok = False
    return int(order) if ok else None


def _inner_coupling_count(values, sweep, order: int) -> int | None:
    """Couplings between two resonators of the design (``screws.inner_couplings``); None if synthesis fails."""
    if values["matrix"] is not None:
        m = values["matrix"]
        return sum(1 for i in range(1, order + 1) for j in range(i + 1, order + 1) if float(m[i][j]) != 0.0)
    from tunekit.filters.synthesis import generalised_chebyshev_matrix  # numpy, only to count coupling screws

    zeros = [_lam(sweep[0], sweep[1], float(z)) for z in values["transmission_zeros_mhz"] or ()]
    try:
        design = generalised_chebyshev_matrix(order, float(values["design_return_loss_db"]), zeros)
    except Exception:  # noqa: BLE001  (the constructor reports why synthesis fails)
        return None
    return sum(1 for i in range(1, order + 1) for j in range(i + 1, order + 1) if design[i, j] != 0.0)


def designer_option_problems(values, given, sweep_start_mhz: float, order: int, non_resonating: list[int],
                             problems: list[str]) -> None:
    """How the designer's options fit the design: Qu per resonator, non-resonating nodes, the two
    dispersion forms, curvatures without rates, a waveguide cutoff below the sweep."""
    q = values["q_unloaded"]
    if isinstance(q, list | tuple) and len(q) != order:
        problems.append(f"filter.q_unloaded: {len(q)} values for {order} resonators; give one number or {order}")
    if non_resonating:
        if values["matrix"] is None:
            problems.append("filter.non_resonating: needs an explicit filter.matrix (a synthesised design has no "
                            "non-resonating nodes); give the matrix with their M[k,k] reactances")
        elif non_resonating[-1] > order:
            problems.append(f"filter.non_resonating: node {non_resonating[-1]} does not exist; valid: 1..{order}")
    cutoff = given.get("dispersion_cutoff_mhz")
    if cutoff is not None and given.get("dispersion_slope") is not None:
        problems.append("filter.dispersion_slope: give either dispersion_cutoff_mhz (a waveguide's dispersion) or "
                        "dispersion_slope (the identified linear form), not both")
    if given.get("screw_curvatures") is not None and given.get("screw_derivatives") is None:
        problems.append("filter.screw_curvatures: needs filter.screw_derivatives (the identified rates the curvatures "
                        "belong to)")
    if cutoff is not None and not cutoff < sweep_start_mhz:
        problems.append(
            f"filter.dispersion_cutoff_mhz: {cutoff:g} MHz is not below the sweep start {sweep_start_mhz:g} MHz; "
            "the guide must propagate over the whole sweep (a cutoff well below the passband)"
        )


def screw_count_problems(values: dict[str, Any], given: dict[str, Any], order: int,
                         couplings: int) -> tuple[int, list[str]]:
    """The screws a design of ``order`` resonators and ``couplings`` inner couplings has (resonator, coupling
    screws when ``coupling_screws``, the two port screws when ``port_coupling_screws``), and what is wrong
    with ``num_screws`` and ``screw_limits`` against that count."""
    coupling = bool(values["coupling_screws"])
    couplings = couplings if coupling else 0
    ports = 2 if given.get("port_coupling_screws") else 0
    count = order + couplings + ports
    what = f"order {order} gives {order} resonator screws" + (
        f" plus {couplings} coupling screws (coupling_screws = true)" if coupling else ""
    ) + (" plus 2 input/output coupling screws (port_coupling_screws = true)" if ports else "")
    problems = []
    if values["num_screws"] is not None and int(values["num_screws"]) != count:
        problems.append(f"filter.num_screws: {values['num_screws']} does not match the design: {what}; valid: {count}")
    limits = values["screw_limits"]
    if limits is not None and len(limits) != count:
        problems.append(f"filter.screw_limits: {len(limits)} [low, high] pairs, but {what}; give {count}")
    return count, problems


def coupling_matrix_table_problems(params: dict[str, Any]) -> list[str]:
    """The problems of a ``coupling-matrix`` table that need no physics, worded as its constructor words them
    (every one of them the constructor finds too): the frequency plan, the design's order and zeros, the
    spec against the design's return loss, the designer options, the screw count and limits and the masks
    against the sweep. ``params``: the field values (None: the preset's)."""
    preset = params.get("preset", "paper-4")
    preset = None if preset == "none" else preset
    given = {k: v for k, v in params.items() if v is not None and k != "bench"}
    values = preset_values(preset, given)
    values.update({k: v for k, v in given.items() if k not in ("preset", "dtype")})
    problems: list[str] = []
    sweep = plan_sweep(values, given, preset, problems)
    order = design_order(values, given, sweep, problems)
    if problems or order is None or sweep is None:
        return problems
    non_resonating = sorted({int(k) for k in given.get("non_resonating", ())})
    designer_option_problems(values, given, sweep[2], order, non_resonating, problems)
    if problems:
        return problems
    # _screws: the count and the limits (the screw law itself is checked when it is built)
    coupling = bool(values["coupling_screws"])
    limits = values["screw_limits"]
    couplings = 0
    if coupling and (values["num_screws"] is not None or limits is not None):
        couplings = _inner_coupling_count(values, sweep, order)
    if couplings is not None:
        problems.extend(screw_count_problems(values, given, order, couplings)[1])
        if not problems and values.get("screw_derivatives") is None:  # screws.monotonic_problems
            low = min(float(lo) for lo, _ in limits) if limits is not None else -float(values["screw_limit"])
            high = max(float(hi) for _, hi in limits) if limits is not None else float(values["screw_limit"])
            nonlinearity = float(values["nonlinearity"])
            edge = low if nonlinearity > 0 else high
            if not 1.0 + nonlinearity * edge > 0.0:
                bound = 1.0 / abs(edge)
                problems.append(
                    f"filter.nonlinearity: {nonlinearity:g} turns a screw back within its travel (its rate "
                    f"1 + nonlinearity * z reaches {1.0 + nonlinearity * edge:.3g} at z = {edge:g}, so two positions "
                    f"give the same matrix); with these screw limits the valid range is -{bound:.4g} < nonlinearity "
                    f"< {bound:.4g}")
    # _spec: the masks against the sweep
    f1, f2, start, stop = sweep
    for i, mask in enumerate(values["rejection_masks"] or ()):
        mask_start, mask_stop = float(mask[0]), float(mask[1])
        if mask_stop <= start or mask_start >= stop:
            problems.append(
                f"filter.rejection_masks[{i}]: {mask_start:g}-{mask_stop:g} MHz lies outside the sweep "
                f"{start:g}-{stop:g} MHz; widen filter.span_mhz or move the mask"
            )
        elif mask_start < f2 and mask_stop > f1:
            problems.append(
                f"filter.rejection_masks[{i}]: {mask_start:g}-{mask_stop:g} MHz overlaps the passband "
                f"{f1:g}-{f2:g} MHz; a rejection mask belongs in a stop band"
            )
    return problems


class ComblineParams(ComponentParams):
    """Parameters of ``combline`` (``tunekit.filters.combline.ComblineFilter``).

    Every parameter left ``None`` takes the preset's value (``preset_values`` of the field).
    """

    preset: Annotated[Annotated[str, AfterValidator(_check_combline_preset)], Field(description=(
        "design: paper-4, chebyshev-6 (11 screws, with coupling screws) or cavity-12 (23 screws): the passband, "
        "sweep, spec, order and screws of the coupling-matrix preset of that name"))] = "paper-4"
    return_loss_db: Annotated[Annotated[float, Field(gt=0, lt=100)] | None, Field(description=(
        "spec: S11 <= -return_loss_db over the passband, dB (default the preset's)"))] = combline_default("return_loss_db")
    design_return_loss_db: Annotated[Annotated[float, Field(gt=0, lt=100)] | None, Field(description=(
        "return loss of the Chebyshev prototype the circuit is synthesised for, dB (default the preset's)"))] = combline_default("design_return_loss_db")
    q_unloaded: Annotated[Annotated[float, Field(allow_inf_nan=True), AfterValidator(_check_combline_q)] | None, Field(description=(
        "unloaded Q of every rod at f0 (inf: lossless; default the preset's)"))] = combline_default("q_unloaded")
    num_points: Annotated[Annotated[int, Field(ge=2, le=MAX_SWEEP_POINTS)] | None, Field(description=(
        "points of the sweep (default the preset's)"))] = combline_default("num_points")
    line_length_deg: Annotated[Annotated[float, Field(gt=5, lt=85)] | None, Field(description=(
        "electrical length of every rod at f0, degrees (combline: 30-60)"))] = combline_default("line_length_deg")
    line_impedance_ohm: Annotated[Annotated[float, Field(gt=10, lt=200)] | None, Field(description=(
        "characteristic impedance of every rod's line to ground, ohm"))] = combline_default("line_impedance_ohm")
    sensitivity: Annotated[Positive | None, Field(description=(
        "resonator screw at mid travel: shift of its rod's resonance, normalised frequency units (the passband is "
        "2 wide) per screw unit (default the coupling-matrix preset's)"))] = combline_default("sensitivity")
    coupling_sensitivity: Annotated[Positive | None, Field(description=(
        "coupling screw at mid travel: change of its normalised coupling per screw unit (default the preset's)"))] = combline_default("coupling_sensitivity")
    loading: Annotated[Annotated[float, Field(gt=0, le=2)] | None, Field(description=(
        "coupling screw at mid travel: shift of each of its two rods' resonance as a fraction of its coupling change"))] = combline_default("loading")
    screw_contact: Annotated[Positive | None, Field(description=(
        "screw position (screw units) at which a screw would touch: its capacitance goes as 1 / (contact - z), so "
        "it bites (1 - z / contact)^-2 times its mid-travel rate; must lie beyond screw_limit"))] = combline_default("screw_contact")
    screw_fringe: Annotated[Annotated[float, Field(ge=0, le=0.2)] | None, Field(description=(
        "fraction of each tuning screw's capacitance that ends on each neighbouring rod (cross-talk)"))] = combline_default("screw_fringe")
    next_coupling: Annotated[Annotated[float, Field(ge=0, le=0.2)] | None, Field(description=(
        "coupled-line admittance between rods two apart, fraction of their adjacent ones' (a parasitic coupling "
        "of the design)"))] = combline_default("next_coupling")
    electric_margin: Annotated[Annotated[float, Field(ge=1, le=10)] | None, Field(description=(
        "with coupling screws: the rods' design mutual capacitance, in units of what a coupling screw draws out of "
        "it at its upper limit (> 1 keeps it positive)"))] = combline_default("electric_margin")
    screw_limit: Annotated[Positive | None, Field(description=(
        "every screw moves within [-screw_limit, +screw_limit], normalised screw units"))] = combline_default("screw_limit")
    length_spread: Annotated[Spread | None, Field(description=(
        "manufacturing: relative standard deviation of every rod's electrical length (default the preset's)"))] = combline_default("length_spread")
    gap_spread: Annotated[Spread | None, Field(description=(
        "manufacturing: relative standard deviation of every screw's gap at mid travel"))] = combline_default("gap_spread")
    q_spread: Annotated[Spread | None, Field(description=(
        "manufacturing: log-normal spread of every rod's Qu"))] = combline_default("q_spread")
    tap_spread: Annotated[Spread | None, Field(description=(
        "manufacturing: relative standard deviation of both tap positions"))] = combline_default("tap_spread")
    coupling_spread: Annotated[Spread | None, Field(description=(
        "manufacturing: relative standard deviation of every coupled-line admittance (rod spacing)"))] = combline_default("coupling_spread")
    parasitic_coupling: Annotated[Spread | None, Field(description=(
        "manufacturing: standard deviation of the seeded couplings between rods the design leaves uncoupled, "
        "normalised coupling units"))] = combline_default("parasitic_coupling")
    port_delay_ps: Annotated[Annotated[float, Field(allow_inf_nan=False)] | None, Field(description=(
        "residual one-way delay at each port after calibration, ps (default the preset's)"))] = combline_default("port_delay_ps")
    port_delay_spread_ps: Annotated[Spread | None, Field(description=(
        "manufacturing / fixture: standard deviation of each port's residual delay, ps"))] = combline_default("port_delay_spread_ps")
    dtype: Annotated[Literal["float32", "float64"], Field(description=(
        "torch dtype of every tensor the model returns (the circuit is solved in float64)"))] = "float32"

    @classmethod
    def check_params(cls, params: ComblineParams) -> list[str]:
        """Problems between parameters that the table alone shows (``combline_table_problems``); whether
        the circuit can be synthesised and its nominal design meets the spec is checked when it is built."""
        fields = _fields(params)
        given = {k: v for k, v in fields.items() if v is not None}
        return combline_table_problems(combline_values(fields["preset"], given))


def combline_table_problems(values: dict[str, Any]) -> list[str]:
    """The problems of a combline's full ``values`` (``presets.combline_values``) that need no physics; its
    constructor raises them before building anything."""
    problems = []
    if values["return_loss_db"] > values["design_return_loss_db"]:
        problems.append(f"filter.return_loss_db: the spec asks {values['return_loss_db']:g} dB but the circuit is "
                        f"synthesised for filter.design_return_loss_db = {values['design_return_loss_db']:g} dB; give "
                        "design_return_loss_db >= return_loss_db")
    if not values["screw_contact"] > values["screw_limit"] * 1.2:
        problems.append(f"filter.screw_contact: {values['screw_contact']:g} must lie beyond 1.2 x filter.screw_limit "
                        f"= {1.2 * values['screw_limit']:g} screw units (a screw may not touch within its travel)")
    return problems
