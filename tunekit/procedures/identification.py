"""Identify a unit on a bench: poke every screw, extract the coupling matrix of each sweep, fit the screw law.

The procedure (``docs/identification.md``):

1. **Plan.** Around the positions ``z0`` the robot stands at, each screw ``k`` alone goes to
   ``z0 + o step e_k`` for every offset ``o`` of ``offsets`` (default ``+1, +2, -1, -2``: +-step and
   +-2 step), then ``held_out`` joint pokes move every screw at once to ``z0 + step u``, ``u``
   uniform in ``[-1, 1]^m`` (seeded), which the fit never sees. A plan that would leave the
   bench's soft limits is refused before the first move, naming the screw.
2. **Measure.** Each pose is reached through the bench's safety layer (``Bench.moves_for`` splits
   a move wider than ``max_move``; every move and sweep is journaled) and measured once; the
   robot returns to ``z0`` at the end. A fault stops the robot, records it and is raised.
3. **Extract.** The centre sweep is fitted from the design (``tunekit.filters.extraction.extract``,
   one Qu per resonator, the recipe's topology); every sweep is then fitted from the centre's
   matrix with one port phase loading shared by all (one fixture: ``shared_phase``) and, with
   ``dispersion``, the couplings' slope across the band.
4. **Fit.** Per entry of the topology, least squares of the extracted matrices on
   ``M(z) = M0 + sum_k J_k dz_k + 0.5 C_k dz_k^2`` (``dz = z - z0``): ``J_k`` is screw k's effect at
   ``z0`` on every entry (its target, cross-talk, loading), ``C_k`` its curvature. The twin's
   screw law at ``z = 0`` is ``D_k = J_k - C_k z0_k``, ``Q_k = C_k`` (``tunekit.filters.identified``).
5. **Judge.** A screw whose effect on its own entry is below ``dead_ratio`` of the recipe model's
   (or within 4 standard errors of zero) is named (``DeadScrewError``; every screw: the bench did
   not move the unit). A sweep the coupling matrix does not explain, or a twin whose S11 on the
   held-out pokes is off by more than ``max_s11_error_db`` (rms), is refused with the worst poke and
   the worst-fitted entry named (``UnexplainedPokesError``): no twin file is written then.

The twin is the recipe's ``[filter]`` table with the identified ``screw_derivatives``,
``screw_curvatures``, ``q_unloaded`` (one per resonator), the fixture (``[filter.bench]``
``port_phase_deg``, ``cable_delay_ns``), ``dispersion_slope`` when fitted, and the declared spreads
of what one unit leaves uncertain.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pydantic
import torch
from pydantic import Field
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.hardware.errors import HardwareError

#: S11 in dB is compared above this floor: a null 5 dB deeper is no model error
S11_FLOOR_DB = -40.0


class IdentificationError(TunekitError):
    """Identification could not produce a twin that explains the unit (exit 1: a failure during a run)."""

    exit_code = 1


class PokePlanError(IdentificationError):
    """A poke plan that would leave the soft limits, or a move the safety layer cut; nothing (more) moved."""

    exit_code = 2


class DeadScrewError(IdentificationError):
    """A screw whose moves did not change the sweep measurably (or none did: the bench did not move the unit)."""


class UnexplainedPokesError(IdentificationError):
    """The fitted screw model does not explain the measured pokes."""


class IdentifySettings(pydantic.BaseModel):
    """How ``tunekit identify`` pokes, fits and judges."""

    model_config = pydantic.ConfigDict(extra="forbid")

    step: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False, description=(
        "poke size, normalised screw units (the paper's tuning step is 0.25)"))] = 0.25
    offsets: Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, description=(
        "each screw alone goes to z0 + offset * step for each offset"))] = [1.0, 2.0, -1.0, -2.0]
    held_out: Annotated[int, Field(ge=1, le=64, description=(
        "joint pokes (every screw at once, within +-step) measured for validation only"))] = 3
    seed: Annotated[int, Field(description="seed of the held-out pokes")] = 0
    dispersion: Annotated[bool, Field(description="fit the couplings' slope across the band (dispersion_slope)")] = False
    couplings: Annotated[list[str], Field(description=(
        "couplings the design lacks to fit too (parasitics), as \"i-j\" (S and L for the ports)"))] = []
    noise_db: Annotated[float, Field(gt=0, description="trace noise of |S| the extraction reads residuals in, dB")] = 0.05
    noise_deg: Annotated[float, Field(gt=0, description="trace noise of the phase, degrees")] = 0.5
    model_tolerance: Annotated[float, Field(ge=0, description=(
        "what the coupling matrix may leave unexplained per point, linear |dS| (tunekit.filters.extraction)"))] = 0.0
    reliable_residual: Annotated[float, Field(gt=0, description=(
        "an extraction whose residual exceeds this many noise units does not explain its sweep"))] = 3.0
    max_s11_error_db: Annotated[float, Field(gt=0, description=(
        "largest rms |S11| error (dB, above -40 dB) of the twin on the held-out pokes for it to be written"))] = 1.0
    dead_ratio: Annotated[float, Field(gt=0, lt=1, description=(
        "a screw moving its own entry by less than this share of the recipe model's rate is dead"))] = 0.1
    crosstalk_spread: Annotated[float, Field(ge=0, le=2, description=(
        "declared spread of the twin's cross-talk over units (one unit does not measure it)"))] = 0.2
    curvature_spread: Annotated[float, Field(ge=0, le=2, description="declared spread of the twin's screw curvature")] = 0.3
    q_spread: Annotated[float, Field(ge=0, le=2, description="declared spread of the twin's Qu over units")] = 0.05
    delay_spread_ns: Annotated[float, Field(ge=0, le=10, description=(
        "declared spread of the residual port delay over units and calibrations, ns"))] = 0.0


@dataclass
class Poke:
    """One pose of the plan: ``screw`` alone at ``offset`` steps (None: the centre or a joint poke)."""

    label: str
    target: np.ndarray
    screw: int | None = None
    offset: float = 0.0
    held_out: bool = False


@dataclass
class Identification:
    """What identification found (plain values in ``report``, the twin as a ``[filter]`` table)."""

    twin: dict[str, Any]
    report: dict[str, Any]
    rates: np.ndarray  # (m, K, K) J_k at z0
    curvatures: np.ndarray  # (m, K, K) C_k
    derivatives: np.ndarray  # (m, K, K) D_k = J_k - C_k z0_k
    centre: np.ndarray  # (K, K) M0
    z0: np.ndarray
    extraction: Any = None
    poses: list[Poke] = field(default_factory=list)


# -- the plan -----------------------------------------------------------------------------------


def poke_plan(z0: np.ndarray, low: np.ndarray, high: np.ndarray, names: list[str],
              settings: IdentifySettings) -> list[Poke]:
    """The poses (module docstring, 1.), the centre first.

    Raises:
        PokePlanError: a pose beyond a soft limit, naming every screw and pose that would be.
    """
    z0 = np.asarray(z0, dtype=np.float64)
    m = z0.shape[0]
    plan = [Poke("centre", z0.copy())]
    problems = []
    for k in range(m):
        for o in settings.offsets:
            target = z0.copy()
            target[k] += o * settings.step
            plan.append(Poke(f"{names[k]} {o * settings.step:+.3g}", target, screw=k, offset=float(o)))
            if not low[k] <= target[k] <= high[k]:
                problems.append(f"{names[k]} at {z0[k]:+.3f} would go to {target[k]:+.3f} ({o * settings.step:+.3g}), beyond "
                                f"its soft limit [{low[k]:g}, {high[k]:g}]")
    generator = np.random.default_rng(settings.seed)
    for h in range(settings.held_out):
        target = z0 + settings.step * generator.uniform(-1.0, 1.0, m)
        plan.append(Poke(f"held-out {h + 1}", target, held_out=True))
        for k in np.flatnonzero((target < low) | (target > high)):
            problems.append(f"{names[k]} at {z0[k]:+.3f} would go to {target[k]:+.3f} in held-out poke {h + 1}, beyond "
                            f"its soft limit [{low[k]:g}, {high[k]:g}]")
    if problems:
        raise PokePlanError("identify: refused the poke plan before the first move: " + "; ".join(problems)
                            + f". Move those screws at least {max(abs(o) for o in settings.offsets) * settings.step:g} "
                            "inside their limits, or lower --step; nothing moved")
    return plan


def _record_fault(bench, error: Exception, positions) -> None:
    if bench.journal is not None:
        try:
            bench.journal.record("fault", error=type(error).__name__, message=str(error), during="identify",
                                 positions=positions, resumable=False)
        except Exception:
            pass


def run_plan(bench, plan: list[Poke], console=None) -> tuple[np.ndarray, list, int]:
    """Measure every pose; returns ``(positions (n, m), sweeps, moves)`` and leaves the robot at ``z0``.

    Raises:
        PokePlanError: the safety layer cut a move (robot stopped, fault journaled).
        HardwareError: the bench's own (robot stopped, fault journaled by the bench).
    """
    positions, sweeps, moves = [], [], 0
    try:
        for i, poke in enumerate([*plan, Poke("back to the start", plan[0].target)]):
            delta = poke.target - bench.last_positions()
            for move in bench.moves_for(delta):
                record = bench.move(move)
                moves += 1
                if np.any(record["limited"]):
                    cut = [n for n, c in zip(bench.screw_names, record["limited"]) if c]
                    error = PokePlanError(f"identify: the bench cut the move to pose {poke.label!r} at screw(s) "
                                          f"{', '.join(cut)} (a soft limit or max_move); the pokes would not be where "
                                          "planned, so identification stopped")
                    raise error
            if i == len(plan):
                break
            sweep = bench.measure()
            if sweep.s21 is None:
                raise IdentificationError("identify: the VNA measures S11 only; identification needs S21 too (a 2-port sweep)")
            positions.append(bench.last_positions())
            sweeps.append(sweep)
            if bench.journal is not None:
                bench.journal.record("note", text="identify pose", pose=poke.label, held_out=poke.held_out,
                                     positions=bench.last_positions())
            if console is not None:
                console.print(f"  pose {i + 1}/{len(plan)} {poke.label}", highlight=False)
    except HardwareError:
        bench.stop(reason="fault")
        raise
    except (IdentificationError, KeyboardInterrupt) as exc:
        bench.stop(reason="fault" if isinstance(exc, IdentificationError) else "interrupt")
        if isinstance(exc, IdentificationError):
            _record_fault(bench, exc, bench.last_positions())
        raise
    return np.stack(positions), sweeps, moves


# -- the fit ------------------------------------------------------------------------------------


def screw_rates(model, units: TensorDict, positions: np.ndarray) -> np.ndarray:
    """``(m, K, K)`` ``dM/dz_k`` of ``model``'s unit at ``positions`` ``(m,)``: central differences, exact for the
    quadratic screw law of ``coupling-matrix`` (truth on a loopback bench)."""
    z = torch.as_tensor(np.asarray(positions, dtype=np.float64), dtype=torch.float64)
    m = z.shape[0]
    h = 1e-3
    probes = torch.cat((z + h * torch.eye(m, dtype=torch.float64), z - h * torch.eye(m, dtype=torch.float64)))
    matrix = model.matrix(probes.to(model.dtype), units).to(torch.float64)
    return ((matrix[:m] - matrix[m:]) / (2 * h)).cpu().numpy()


@dataclass
class ScrewLaw:
    """The least-squares screw law of extracted matrices (``fit_screw_law``)."""

    centre: np.ndarray  # (E,) M0
    rates: np.ndarray  # (m, E) J_k
    curvatures: np.ndarray  # (m, E) C_k
    rate_error: np.ndarray  # (m, E) standard error of J_k
    residual: np.ndarray  # (E,) rms residual of each entry over the poses
    curvature_fitted: np.ndarray  # (m,) bool: the screw stood at 3 or more positions


def fit_screw_law(positions: np.ndarray, values: np.ndarray, z0: np.ndarray, names: list[str]) -> ScrewLaw:
    """Least squares of ``values`` ``(n, E)`` (extracted entries) on ``M0 + sum J_k dz_k + 0.5 C_k dz_k^2``.

    Raises:
        DeadScrewError: a screw that stood at one position only (never poked: nothing can be said of it).
    """
    dz = np.asarray(positions, dtype=np.float64) - np.asarray(z0, dtype=np.float64)[None]
    n, m = dz.shape
    distinct = np.array([len(np.unique(np.round(dz[:, k], 6))) for k in range(m)])
    never = [names[k] for k in range(m) if distinct[k] < 2]
    if never:
        raise DeadScrewError(f"identify: screw(s) {', '.join(never)} never moved in these measurements, so their effect is "
                             "unknown; poke every screw (tunekit identify --bench) or give a journal in which they move")
    curved = distinct >= 3
    columns = [np.ones((n, 1)), dz, 0.5 * dz[:, curved] ** 2]
    x = np.concatenate(columns, axis=1)
    beta, *_ = np.linalg.lstsq(x, values, rcond=None)
    residual = values - x @ beta
    dof = max(n - x.shape[1], 1)
    sigma2 = (residual**2).sum(axis=0) / dof  # (E,)
    covariance = np.linalg.pinv(x.T @ x)
    rate_error = np.sqrt(np.outer(np.diag(covariance)[1 : m + 1], sigma2))
    curvatures = np.zeros((m, values.shape[1]))
    curvatures[curved] = beta[1 + m :]
    return ScrewLaw(beta[0], beta[1 : m + 1], curvatures, rate_error, np.sqrt((residual**2).mean(axis=0)), curved)


def _extraction_settings(model, topology, settings: IdentifySettings) -> dict[str, Any]:
    from tunekit.filters.extraction import NoiseModel

    noise = NoiseModel(settings.noise_db, settings.noise_deg, model_error=settings.model_tolerance)
    q = model.values.get("q_unloaded", math.inf)
    q0 = float(np.mean(q)) if isinstance(q, list | tuple) else float(q)
    return dict(passband_mhz=(model.plan.f1_mhz, model.plan.f2_mhz), design=model.design, q_unloaded=q0,
                topology=topology, per_resonator_q=True, noise=noise, reliable_residual=settings.reliable_residual,
                dispersion=settings.dispersion, seed=settings.seed)


def extract_centre(frequencies, s11, s21, common: dict[str, Any]):
    """The first sweep (a detuned unit, as the robot found it) from a rational fit of it, which needs no design
    start (``tunekit.filters.rational``); from the design (with restarts) when that does not explain it."""
    from tunekit.filters.extraction import extract
    from tunekit.filters.rational import rational_start

    try:
        rs = rational_start(frequencies, s11[:1], s21[:1], None, passband_mhz=common["passband_mhz"],
                            topology=common["topology"])
        centre = extract(frequencies, s11[:1], s21[:1], None, start=rs.matrix, start_phase=rs.phase, start_loss=rs.loss,
                         restarts=0, **common)
    except TunekitError:
        centre = None
    if centre is None or not bool(centre.reliable[0]):
        other = extract(frequencies, s11[:1], s21[:1], None, **common)
        if centre is None or float(other.residual[0]) < float(centre.residual[0]):
            centre = other
    return centre


def extract_poses(frequencies, s11, s21, starts: torch.Tensor, like, common: dict[str, Any]):
    """Every sweep from its own start matrix ``(n, K, K)`` (a prediction of the pose), with the loss, phase
    loading and dispersion of ``like`` (one row) to start from and one port phase loading shared by all."""
    from tunekit.filters.extraction import extract

    n = s11.shape[0]
    dispersion = None if like.dispersion is None else like.dispersion[:1].expand(n, -1)
    return extract(frequencies, s11, s21, None, start=starts, start_phase=like.phase[:1].expand(n, -1),
                   start_loss=like.loss[:1].expand(n, -1), start_dispersion=dispersion, shared_phase=True, restarts=2,
                   **common)


def _law_matrices(law: ScrewLaw, dz: np.ndarray, topology) -> torch.Tensor:
    """``(n, K, K)`` the screw law's matrices at offsets ``dz`` ``(n, m)`` from its centre."""
    entries = law.centre[None] + dz @ law.rates + 0.5 * (dz**2) @ law.curvatures
    return topology.matrix(torch.as_tensor(entries, dtype=torch.float64))


def _first_reliable(fit):
    """A one-row view of ``fit`` (its first reliable row, else its first) to start loss, phase and dispersion from."""
    rows = fit.reliable.nonzero().flatten()
    i = int(rows[0]) if rows.numel() else 0
    shared = fit.extra.get("shared_phase")
    phase = fit.phase[i : i + 1] if shared is None else shared[None]
    return type("Row", (), {"phase": phase, "loss": fit.loss[i : i + 1],
                            "dispersion": None if fit.dispersion is None else fit.dispersion[i : i + 1]})


def _rows_from(fit, other, take: torch.Tensor):
    """``fit`` with the rows ``take`` (``(n,)`` bool) of ``other``; the shared phase of ``other`` when it gave any."""
    import dataclasses

    pick = lambda a, b: torch.where(take.reshape(-1, *([1] * (a.dim() - 1))), b, a)  # noqa: E731
    changes = {name: pick(getattr(fit, name), getattr(other, name))
               for name in ("matrix", "loss", "phase", "residual", "residual_abs", "fit_error_db", "worst_error_db",
                            "reliable")}
    if fit.dispersion is not None and other.dispersion is not None:
        changes["dispersion"] = pick(fit.dispersion, other.dispersion)
    extra = dict(fit.extra)
    if "shared_phase" in other.extra:
        extra["shared_phase"] = other.extra["shared_phase"]
    return dataclasses.replace(fit, extra=extra, **changes)


def _fixture(phase: np.ndarray, plan) -> tuple[list[float], list[float]]:
    """``(port_phase_deg, cable_delay_ns)`` of the extraction's ``a1, b1, a2, b2`` (``tunekit.filters.bench``'s form)."""
    f0, bw = plan.centre_mhz, plan.bandwidth_mhz
    thetas, taus = [], []
    for a, b in ((phase[0], phase[1]), (phase[2], phase[3])):
        tau = float(b) * 1e3 / (4.0 * math.pi * bw)  # ns: b = 4 pi tau BW
        theta = 0.5 * float(a) - tau * 2.0 * math.pi * f0 * 1e-3  # rad, defined modulo pi (the reflection sees 2 theta)
        theta = (theta + 0.5 * math.pi) % math.pi - 0.5 * math.pi
        thetas.append(math.degrees(theta))
        taus.append(tau)
    return thetas, taus


def _db(s: torch.Tensor) -> torch.Tensor:
    return (20.0 * torch.log10(s.abs().clamp_min(1e-12))).clamp_min(S11_FLOOR_DB)


def twin_table(base: dict[str, Any], derivatives: np.ndarray, curvatures: np.ndarray, q_unloaded: list[float],
               fixture: tuple[list[float], list[float]] | None, dispersion_slope: float | None,
               settings: IdentifySettings) -> dict[str, Any]:
    """The recipe's ``[filter]`` table ``base`` with the identified screw model, Qu, fixture, dispersion and spreads."""
    table = {k: v for k, v in base.items() if k not in ("sensitivity", "leakage", "coupling_sensitivity", "loading",
                                                       "nonlinearity", "screw_derivatives", "screw_curvatures")}
    clean = lambda a: [[[round(float(v), 9) + 0.0 for v in row] for row in k] for k in a]  # noqa: E731
    table["screw_derivatives"] = clean(derivatives)
    table["screw_curvatures"] = clean(curvatures)
    table["q_unloaded"] = [float(round(q, 1)) if math.isfinite(q) else math.inf for q in q_unloaded]
    if dispersion_slope is not None:
        table.pop("dispersion_cutoff_mhz", None)
        table["dispersion_slope"] = round(float(dispersion_slope), 6)
    if fixture is not None:
        bench = dict(table.get("bench") or {})
        bench["port_phase_deg"] = [round(v, 4) for v in fixture[0]]
        bench["cable_delay_ns"] = [round(v, 6) for v in fixture[1]]
        table["bench"] = bench
    for name in ("crosstalk_spread", "curvature_spread", "q_spread", "delay_spread_ns"):
        value = getattr(settings, name)
        if value > 0:
            table[name] = value
    return table


def _build_filter(table: dict[str, Any]):
    from tunekit.plugins import registry
    from tunekit.registry import validate_params

    table = dict(table)
    component = registry("filter").get(table.pop("kind", "coupling-matrix"))
    return component.build(validate_params(component.params, table, "filter"))


def fit_twin(model, base_table: dict[str, Any], positions: np.ndarray, frequencies, s11, s21, held_out: np.ndarray,
             names: list[str], settings: IdentifySettings, z0: np.ndarray | None = None,
             labels: list[str] | None = None) -> Identification:
    """Everything after the measurements (module docstring, 3.-5.): extraction, fit, twin, verdict.

    Args:
        model: the recipe's ``coupling-matrix`` filter (design, topology, screw names, expected rates).
        base_table: its ``[filter]`` table as the recipe gives it.
        positions: ``(n, m)`` where each sweep was measured.
        frequencies, s11, s21: ``(P,)`` MHz and ``(n, P)`` complex sweeps.
        held_out: ``(n,)`` bool, the sweeps kept out of the fit.
        names: screw names.
        settings: identification settings.
        z0: the expansion point (default the first pose).
        labels: a name per sweep for the messages (default ``pose i``).
    """
    from tunekit.filters.diagnose import coupling_pairs, screw_jacobian
    from tunekit.filters.extraction import Topology

    positions = np.asarray(positions, dtype=np.float64)
    z0 = positions[0].copy() if z0 is None else np.asarray(z0, dtype=np.float64)
    topology = Topology.of_design(model.design, coupling_pairs(settings.couplings, model.design.shape[0])
                                  if settings.couplings else None)
    train = ~np.asarray(held_out, dtype=bool)
    labels = labels or [f"pose {i}" for i in range(len(positions))]
    expected = screw_jacobian(model).to(torch.float64)
    started = time.perf_counter()
    fit = _extract_poses_twice(model, topology, settings, positions, z0, train, names, frequencies, s11, s21, expected)
    extraction_s = time.perf_counter() - started
    unreliable = (~fit.reliable).nonzero().flatten().tolist()
    law = fit_screw_law(positions[train], topology.values(fit.matrix).cpu().numpy()[train], z0, names)
    rates, curvatures, limited = _twin_screw_law(model, topology, law, z0, names)
    derivatives = rates - curvatures * z0[:, None, None]
    centre = _symmetric(topology, model.design.shape[0], law.centre[None])[0]
    if len(unreliable) > len(positions) // 2:
        raise UnexplainedPokesError(
            f"identify: {_unexplained(fit, unreliable, positions, labels, names, settings)}, so no screw law can be read "
            "off them; fit dispersion (--dispersion), parasitic couplings (--coupling i-j) or raise --model-tolerance. "
            "No twin written")
    dead = _dead_screws(model, topology, law, expected.cpu().numpy(), names, settings)
    q_unloaded, fixture, slope = _losses_and_fixture(model, fit, train, settings)
    table = twin_table(base_table, derivatives, curvatures, q_unloaded, fixture, slope, settings)
    entry_names = topology.names()
    m, e = law.rates.shape
    report: dict[str, Any] = {
        "screws": names, "z0": z0.tolist(), "measurements": int(len(positions)), "fit_measurements": int(train.sum()),
        "held_out_measurements": int((~train).sum()), "entries": entry_names,
        "q_unloaded": q_unloaded, "port_phase_deg": fixture[0], "cable_delay_ns": fixture[1],
        "dispersion_slope": slope, "extraction_s": round(extraction_s, 2),
        "extraction_residual": fit.residual.cpu().tolist(), "extraction_reliable": fit.reliable.cpu().tolist(),
        "entry_residual": dict(zip(entry_names, law.residual.tolist())),
        "rates": {names[k]: {entry_names[x]: float(law.rates[k, x]) for x in range(e) if abs(law.rates[k, x]) > 1e-6}
                  for k in range(m)},
        "curvature_fitted": law.curvature_fitted.tolist(), "curvature_limited": limited,
    }
    if dead and unreliable:
        # a screw that does nothing leaves sweeps a coupling matrix explains; with sweeps unexplained its small
        # fitted effect may be the fit's error, so it is named as a suspicion beside the unexplained sweeps
        report["suspected_dead_screws"] = dead
    elif dead:
        report["dead_screws"] = dead
        head = ("identify: no screw changed the sweep measurably, though the robot reported every move: the bench does not "
                "move the unit (a screwdriver not engaged, a slipping coupling, or the wrong unit on the VNA): "
                if len(dead) == m else "identify: screw(s) with no measurable effect: ")
        raise DeadScrewError(head + "; ".join(dead) + ". Check the screw(s) and their coupling to the robot; no twin written")
    rms_db, worst_db = _twin_s11_errors(model, table, positions, s11, z0, centre)
    held = ~train
    report.update({
        "s11_rms_error_db": rms_db.tolist(), "s11_max_error_db": worst_db.tolist(),
        "held_out_s11_rms_error_db": float(rms_db[held].max()) if held.any() else None,
        "held_out_s11_max_error_db": float(worst_db[held].max()) if held.any() else None,
        "fit_s11_rms_error_db": float(rms_db[train].max()),
    })
    problems = []
    if report.get("suspected_dead_screws"):
        problems.append("screw(s) with no clear effect, not certain while sweeps are unexplained: "
                        + "; ".join(report["suspected_dead_screws"]))
    if unreliable:
        problems.append(_unexplained(fit, unreliable, positions, labels, names, settings)
                        + "; fit dispersion (--dispersion), parasitic couplings (--coupling i-j) or raise --model-tolerance")
    if float(rms_db.max()) > settings.max_s11_error_db:
        worst, worst_entry = int(np.argmax(rms_db)), int(np.argmax(law.residual))
        problems.append(f"the twin's S11 misses {'held-out ' if held[worst] else ''}{labels[worst]} by {rms_db[worst]:.2f} dB "
                        f"rms ({worst_db[worst]:.2f} dB at worst) against {settings.max_s11_error_db:g} dB; the screw law "
                        f"fits worst on {entry_names[worst_entry]} (residual {law.residual[worst_entry]:.3g} over the pokes)")
    report["verdict"] = "explained" if not problems else "not explained: " + "; ".join(problems)
    result = Identification(table, report, rates, curvatures, derivatives, centre, z0, fit)
    if problems:
        error = UnexplainedPokesError("identify: the identified model does not explain the pokes: " + "; ".join(problems)
                                      + ". No twin written")
        error.identification = result
        raise error
    return result


def _extract_poses_twice(model, topology, settings, positions, z0, train, names, frequencies, s11, s21, expected):
    """The coupling matrix of every pose, extracted twice.

    Pass 1 starts each pose from the centre moved by the recipe model's rates; pass 2 from the screw law
    pass 1 gave, which brings a pose that converged to a nearby minimum back (a coupling screw's pokes
    move the sweep little, so a small extraction error is a large error of its rate). Each pose keeps
    the pass with the smaller residual."""
    frequencies = torch.as_tensor(frequencies, dtype=torch.float64)
    common = _extraction_settings(model, topology, settings)
    dz = torch.as_tensor(positions - z0[None])
    centre_fit = extract_centre(frequencies, s11, s21, common)
    starts = centre_fit.matrix + torch.einsum("nm,mij->nij", dz, expected)
    fit = extract_poses(frequencies, s11, s21, starts, centre_fit, common)
    law = fit_screw_law(positions[train], topology.values(fit.matrix).cpu().numpy()[train], z0, names)
    predicted = _law_matrices(law, positions - z0[None], topology)
    again = extract_poses(frequencies, s11, s21, predicted, _first_reliable(fit), common)
    better = again.residual < fit.residual
    return _rows_from(fit, again, better) if bool(better.any()) else fit


def _symmetric(topology, size: int, entries: np.ndarray) -> np.ndarray:
    """``(n, E)`` topology entries as ``(n, size, size)`` symmetric matrices."""
    rows, cols = (t.numpy() for t in topology.index())
    out = np.zeros((entries.shape[0], size, size))
    out[:, rows, cols] = entries
    out[:, cols, rows] = entries
    return out


def _twin_screw_law(model, topology, law, z0: np.ndarray, names: list[str]):
    """The fitted law as the twin's ``(m, K, K)`` rates and curvatures, and the screws whose curvature was cut.

    An off-target effect within 3 standard errors of zero is the extraction's scatter, not cross-talk,
    and is set to zero. The curvature is measured over +-2 steps and extrapolated over the travel:
    where it would turn the screw back (a poorly seen curvature of a weak screw), it is cut so the rate
    keeps a fifth of its value."""
    size = model.design.shape[0]
    targets = {topology.entries.index((min(i, j), max(i, j))) for i, j in model.screw_model.targets
               if (min(i, j), max(i, j)) in topology.entries}
    noise_only = (np.abs(law.rates) < 3.0 * law.rate_error)
    noise_only[:, sorted(targets)] = False
    law.rates[noise_only] = 0.0
    law.curvatures[noise_only] = 0.0
    rates, curvatures = _symmetric(topology, size, law.rates), _symmetric(topology, size, law.curvatures)
    low, high = model.screw_model.low, model.screw_model.high
    limited = []
    for k, (i, j) in enumerate(model.screw_model.targets):
        rate, bend = rates[k, i, j], curvatures[k, i, j]
        worst = min(bend * (low[k] - z0[k]), bend * (high[k] - z0[k])) * math.copysign(1.0, rate)
        if rate != 0.0 and worst < -0.8 * abs(rate):
            factor = 0.8 * abs(rate) / -worst
            curvatures[k] *= factor
            limited.append(f"{names[k]} (x{factor:.2f})")
    return rates, curvatures, limited


def _unexplained(fit, unreliable: list[int], positions, labels: list[str], names: list[str], settings) -> str:
    """'k of n sweeps are not explained ... (worst: ...)', naming the worst sweep and where it was measured."""
    worst = max(unreliable, key=lambda i: float(fit.residual[i]))
    return (f"{len(unreliable)} of {len(positions)} sweeps are not explained by a coupling matrix of the design's "
            f"topology (worst: {labels[worst]} at {', '.join(f'{n}={v:+.3f}' for n, v in zip(names, positions[worst]))}, "
            f"residual {float(fit.residual[worst]):.1f} noise units against {settings.reliable_residual:g})")


def _dead_screws(model, topology, law, expected: np.ndarray, names: list[str], settings) -> list[str]:
    """Screws whose own entry moved less than ``dead_ratio`` of the recipe model's rate or than 4 standard errors."""
    entry_names = topology.names()
    dead = []
    for k, (i, j) in enumerate(model.screw_model.targets):
        if (min(i, j), max(i, j)) not in topology.entries:
            continue
        index = topology.entries.index((min(i, j), max(i, j)))
        own, want, error = abs(law.rates[k, index]), abs(expected[k, i, j]), law.rate_error[k, index]
        if own < settings.dead_ratio * want or own < 4.0 * error:
            dead.append(f"{names[k]} (moved {entry_names[index]} by {law.rates[k, index]:+.4g} per unit, the recipe's model "
                        f"{expected[k, i, j]:+.4g}, standard error {error:.2g})")
    return dead


def _losses_and_fixture(model, fit, train: np.ndarray, settings):
    """Per-resonator Qu (median over the fitted poses), the fixture (port phase, delay) and the dispersion slope."""
    keep = torch.as_tensor(train)
    q_values = fit.q_unloaded[keep].cpu().numpy()
    q_unloaded = [float(np.median(q_values[:, r])) for r in range(q_values.shape[1])]
    shared = fit.extra.get("shared_phase")
    phase = (shared if shared is not None else fit.phase[keep].mean(dim=0)).cpu().numpy()
    slope = float(fit.dispersion[keep].mean()) if settings.dispersion and fit.dispersion is not None else None
    return q_unloaded, _fixture(phase, model.plan), slope


def _twin_s11_errors(model, table: dict[str, Any], positions: np.ndarray, s11, z0: np.ndarray, centre: np.ndarray):
    """The twin's S11 error on every sweep, dB: ``(n,)`` rms and worst point.

    The identified unit in the twin's unit form (z* = z0, s = 1, coupling error M0 - design), so the
    file written is what is judged."""
    judged = {k: v for k, v in table.items() if k not in ("crosstalk_spread", "curvature_spread", "q_spread",
                                                          "delay_spread_ns", "bench")}
    judged["dtype"] = "float64"
    try:
        twin = _build_filter(judged)
    except TunekitError as exc:
        raise UnexplainedPokesError(f"identify: the identified model is not a valid filter model: {exc}. No twin "
                                    "written") from None
    m = positions.shape[1]
    unit = TensorDict({"seed": torch.zeros(1, dtype=torch.int64), "tuned_screws": torch.as_tensor(z0)[None],
                       "sensitivity": torch.ones(1, m, dtype=torch.float64),
                       "coupling_error": torch.as_tensor(centre - model.design)[None]}, batch_size=[1])
    predicted = twin.measure(torch.as_tensor(positions), unit)
    error_db = (_db(predicted.s11.to(torch.complex128)) - _db(torch.as_tensor(s11))).abs()
    return torch.sqrt((error_db**2).mean(dim=1)).cpu().numpy(), error_db.amax(dim=1).cpu().numpy()


# -- several units -------------------------------------------------------------------------------

#: the fewest identified units whose scatter a twin's spread is read from
MIN_POPULATION = 2


def _pooled_std(logs: list[np.ndarray]) -> tuple[float, int]:
    """The pooled standard deviation of groups of values (each group's own mean taken out: one group
    per screw, resonator or port), and the number of values it rests on; ``(0.0, 0)`` without two
    values in any group."""
    squares, dof, count = 0.0, 0, 0
    for group in logs:
        group = np.asarray(group, dtype=float)
        group = group[np.isfinite(group)]
        if group.size >= 2:
            squares += float(((group - group.mean()) ** 2).sum())
            dof += group.size - 1
            count += group.size
    return (math.sqrt(squares / dof) if dof else 0.0), count


def population_twin(model, base_table: dict[str, Any], units: list[Identification],
                    settings: IdentifySettings) -> tuple[dict[str, Any], dict[str, Any]]:
    """One twin of a design from the identifications of several of its units.

    The nominal screw law is the mean over the units of each screw's ``D_k`` and ``Q_k`` (each unit's
    screw first brought to the common scale of its own-entry rate), Qu the geometric mean per
    resonator, the fixture and the dispersion slope the mean. The spreads the twin draws units from
    are the scatter over the identified units, in the twin's own terms (``tunekit.filters.identified``):
    ``sensitivity_spread`` the std of log own-entry rate per screw, ``crosstalk_spread`` of log of the
    off-target part's scale (screws with cross-talk), ``curvature_spread`` of log of the own-entry
    curvature's scale, ``q_spread`` of log Qu per resonator, ``delay_spread_ns`` of the port delay. A
    spread no unit measures (fewer than two values) keeps its declared value; where z* lies
    (``offset_spread``) the pokes do not tell, so the recipe's stays.

    Returns:
        ``(filter table, report)``; the report names each spread, the values it rests on and the units.

    Raises:
        IdentificationError: fewer than two units, or a screw whose own-entry rate changes sign.
    """
    if len(units) < MIN_POPULATION:
        raise IdentificationError(f"identify: a population twin needs at least {MIN_POPULATION} identified units, got "
                                  f"{len(units)}; give --journal once per unit")
    law = _common_screw_law(model, units)
    losses = _common_losses_and_fixture(units)
    measured = {"sensitivity_spread": _pooled_std(list(law.log_own.T)), **law.shape_spreads(), **losses.spreads}
    declared = {"sensitivity_spread": base_table.get("sensitivity_spread"), **{
        name: getattr(settings, name) for name in ("crosstalk_spread", "curvature_spread", "q_spread", "delay_spread_ns")}}
    spreads, sources = {}, {}
    for name, (value, count) in measured.items():
        if count >= 2:
            spreads[name], sources[name] = round(value, 6), f"measured over {count} values of {len(units)} units"
        else:
            spreads[name], sources[name] = declared[name], "declared (the units do not measure it)"
    twin_settings = settings.model_copy(update={k: v for k, v in spreads.items() if k != "sensitivity_spread"
                                                and v is not None})
    table = twin_table(base_table, law.d_mean, law.q_mean, losses.qu_mean, losses.fixture, losses.slope, twin_settings)
    if spreads["sensitivity_spread"] is not None:
        table["sensitivity_spread"] = spreads["sensitivity_spread"]
    try:
        _build_filter({"kind": "coupling-matrix", **table})
    except TunekitError as exc:
        raise IdentificationError(f"identify: the twin of the {len(units)} units is not a valid filter model: {exc}. "
                                  "No twin written") from None
    return table, _population_report(units, spreads, sources, losses)


@dataclass
class _CommonLaw:
    """The units' screw laws on a common scale: ``d_common``/``q_common`` ``(n, m, K, K)``, their means, and
    ``log_own`` ``(n, m)`` the log own-entry rate of each unit's screw."""

    targets: list[tuple[int, int]]
    log_own: np.ndarray
    d_common: np.ndarray
    q_common: np.ndarray
    d_mean: np.ndarray
    q_mean: np.ndarray

    def shape_spreads(self) -> dict[str, tuple[float, int]]:
        """``crosstalk_spread`` (log scale of each screw's off-target part, where it has one) and
        ``curvature_spread`` (log scale of its own-entry curvature), pooled over the screws."""
        m = len(self.targets)
        rows, cols = np.array([t[0] for t in self.targets]), np.array([t[1] for t in self.targets])
        off = np.ones(self.d_mean.shape, dtype=bool)  # (m, K, K): every entry but the screw's own
        off[np.arange(m), rows, cols] = False
        off[np.arange(m), cols, rows] = False
        crosstalk_logs, curvature_logs = [], []
        for k in range(m):
            nominal = self.d_mean[k][off[k]]
            if np.linalg.norm(nominal) > 1e-3 * abs(self.d_mean[k, rows[k], cols[k]]):
                ratios = np.array([float(u[k][off[k]] @ nominal) / float(nominal @ nominal) for u in self.d_common])
                crosstalk_logs.append(np.log(ratios[ratios > 0]))
            bend = self.q_mean[k, rows[k], cols[k]]
            if abs(bend) > 1e-9:
                ratios = self.q_common[:, k, rows[k], cols[k]] / bend
                curvature_logs.append(np.log(ratios[ratios > 0]))
        return {"crosstalk_spread": _pooled_std(crosstalk_logs), "curvature_spread": _pooled_std(curvature_logs)}


def _common_screw_law(model, units: list[Identification]) -> _CommonLaw:
    """Each unit's ``D_k``, ``Q_k`` divided by its screw's own-entry rate against the units' geometric mean."""
    targets = [tuple(int(i) for i in t) for t in model.screw_model.targets]
    m = len(targets)
    rows, cols = np.array([t[0] for t in targets]), np.array([t[1] for t in targets])
    d = np.stack([u.derivatives for u in units])  # (n, m, K, K)
    q = np.stack([u.curvatures for u in units])
    own = d[:, np.arange(m), rows, cols]  # (n, m)
    flipped = [model.screw_names[k] for k in range(m) if not (np.all(own[:, k] > 0) or np.all(own[:, k] < 0))]
    if flipped:
        raise IdentificationError(f"identify: the rate of screw(s) {', '.join(flipped)} on their own entry changes sign "
                                  "between the units; they cannot share one screw law")
    log_own = np.log(np.abs(own))
    scale = np.exp(log_own - log_own.mean(axis=0))[:, :, None, None]  # each unit's screw against the common scale
    d_common, q_common = d / scale, q / scale
    return _CommonLaw(targets, log_own, d_common, q_common, d_common.mean(axis=0), q_common.mean(axis=0))


@dataclass
class _CommonLosses:
    """Qu per resonator (geometric mean, ``inf`` where a unit has none), the mean fixture and dispersion slope,
    and the ``q_spread`` / ``delay_spread_ns`` the units measure."""

    qu_mean: list[float]
    fixture: tuple[list[float], list[float]] | None
    slope: float | None
    spreads: dict[str, tuple[float, int]]


def _common_losses_and_fixture(units: list[Identification]) -> _CommonLosses:
    qu = np.array([[float(v) for v in u.twin["q_unloaded"]] for u in units])  # (n, N)
    finite = np.isfinite(qu).all(axis=0)
    log_qu = np.log(qu)
    qu_mean = [float(np.exp(log_qu[:, i].mean())) if finite[i] else math.inf for i in range(qu.shape[1])]
    benches = [u.twin.get("bench") or {} for u in units]
    fixture, delay_values = None, []
    if all("cable_delay_ns" in b for b in benches):
        phase = np.array([b["port_phase_deg"] for b in benches], dtype=float)
        delay = np.array([b["cable_delay_ns"] for b in benches], dtype=float)
        fixture = (phase.mean(axis=0).tolist(), delay.mean(axis=0).tolist())
        delay_values = [delay[:, 0], delay[:, 1]]  # plain values: their std is the spread, in ns
    slopes = [u.twin["dispersion_slope"] for u in units if u.twin.get("dispersion_slope") is not None]
    spreads = {"q_spread": _pooled_std([log_qu[:, i] for i in range(qu.shape[1]) if finite[i]]),
               "delay_spread_ns": _pooled_std(delay_values)}
    return _CommonLosses(qu_mean, fixture, float(np.mean(slopes)) if slopes else None, spreads)


def _population_report(units: list[Identification], spreads, sources, losses: _CommonLosses) -> dict[str, Any]:
    """What ``identify --journal ... --journal ...`` reports: the spreads and their sources, and the units' fidelity."""
    def worst(key: str) -> float:
        return max(u.report.get(key) or 0.0 for u in units)

    fixture = losses.fixture
    return {
        "units": len(units), "spreads": spreads, "spread_sources": sources,
        "per_unit": [{key: u.report.get(key) for key in ("journal", "measurements", "held_out_s11_rms_error_db",
                                                           "q_unloaded", "cable_delay_ns")} for u in units],
        "measurements": int(sum(u.report.get("measurements", 0) for u in units)),
        "held_out_measurements": int(sum(u.report.get("held_out_measurements", 0) for u in units)),
        "moves": int(sum(u.report.get("moves", 0) for u in units)),
        "held_out_s11_rms_error_db": max(h for u in units if (h := u.report.get("held_out_s11_rms_error_db")) is not None),
        "held_out_s11_max_error_db": worst("held_out_s11_max_error_db"),
        "fit_s11_rms_error_db": worst("fit_s11_rms_error_db"),
        "q_unloaded": losses.qu_mean,
        "port_phase_deg": fixture[0] if fixture else [0.0, 0.0], "cable_delay_ns": fixture[1] if fixture else [0.0, 0.0],
        "dispersion_slope": losses.slope, "verdict": "explained (every unit)",
    }


# -- the procedures -------------------------------------------------------------------------------


def identify_bench(bench, model, base_table: dict[str, Any], settings: IdentifySettings | None = None,
                   console=None) -> Identification:
    """Identify the unit on a connected ``bench`` against the recipe's filter ``model`` (module docstring).

    Raises:
        PokePlanError, DeadScrewError, UnexplainedPokesError, HardwareError: the robot stopped, the journal complete.
    """
    settings = settings or IdentifySettings()
    if model.num_screws != bench.num_screws:
        raise IdentificationError(f"identify: the recipe's filter has {model.num_screws} screws "
                                  f"({', '.join(model.screw_names)}), the bench {bench.num_screws} "
                                  f"({', '.join(bench.screw_names)})")
    z0 = bench.positions()
    low, high = bench.limits()
    plan = poke_plan(z0, low, high, list(bench.screw_names), settings)
    if bench.journal is not None:
        bench.journal.record("note", text="identify plan", poses=[p.label for p in plan], step=settings.step,
                             positions=z0)
    positions, sweeps, moves = run_plan(bench, plan, console)
    frequencies = sweeps[0].frequencies_mhz
    s11 = torch.as_tensor(np.stack([s.s11 for s in sweeps]), dtype=torch.complex128)
    s21 = torch.as_tensor(np.stack([s.s21 for s in sweeps]), dtype=torch.complex128)
    held = np.array([p.held_out for p in plan])
    try:
        result = fit_twin(model, base_table, positions, frequencies, s11, s21, held, list(bench.screw_names), settings, z0,
                          [p.label for p in plan])
    except IdentificationError as exc:
        _record_fault(bench, exc, bench.last_positions())
        raise
    result.report.update({"moves": moves, "poses": [p.label for p in plan]})
    result.poses = plan
    if bench.journal is not None:
        bench.journal.record("note", text="identified", verdict=result.report["verdict"], moves=moves,
                             held_out_s11_rms_error_db=result.report["held_out_s11_rms_error_db"])
    return result


def identify_journal(journal: str | Path, model, base_table: dict[str, Any],
                     settings: IdentifySettings | None = None) -> Identification:
    """Identify from the measurements of an earlier journal (no move): its sweeps and positions, ``held_out`` of
    them (seeded, never the first) kept for validation."""
    from tunekit.filters.diagnose import read_touchstone
    from tunekit.hardware.journal import read_journal

    settings = settings or IdentifySettings()
    folder = Path(journal)
    records = [r for r in read_journal(folder) if r.get("type") == "measure" and r.get("touchstone")]
    if len(records) < 2 * model.num_screws + 2 + settings.held_out:
        raise IdentificationError(f"identify --journal {folder}: {len(records)} measurements with sweeps; fitting "
                                  f"{model.num_screws} screws (rate and curvature each) and holding {settings.held_out} out "
                                  f"needs at least {2 * model.num_screws + 2 + settings.held_out}")
    positions = np.array([r["positions"] for r in records], dtype=np.float64)
    if positions.shape[1] != model.num_screws:
        raise IdentificationError(f"identify --journal {folder}: its positions have {positions.shape[1]} screws, the "
                                  f"recipe's filter {model.num_screws}")
    sweeps = [read_touchstone(folder / r["touchstone"]) for r in records]
    if any(s.s21 is None for s in sweeps):
        raise IdentificationError(f"identify --journal {folder}: its sweeps hold S11 only; identification needs S21")
    frequencies = sweeps[0].frequencies_mhz
    s11 = torch.cat([s.s11 for s in sweeps]).to(torch.complex128)
    s21 = torch.cat([s.s21 for s in sweeps]).to(torch.complex128)
    held = np.zeros(len(records), dtype=bool)
    held[1 + np.random.default_rng(settings.seed).choice(len(records) - 1, settings.held_out, replace=False)] = True
    result = fit_twin(model, base_table, positions, frequencies, s11, s21, held, list(model.screw_names), settings,
                      positions[0])
    result.report.update({"moves": 0, "journal": str(folder)})
    return result


def identify(recipe_path: str | Path, out: str | Path, *, bench_path: str | Path | None = None,
             journal: str | Path | list[str | Path] | None = None, settings: IdentifySettings | None = None,
             overrides=(), console=None) -> Identification:
    """``tunekit identify``: identify on a bench (or from a journal) and write the twin recipe ``out`` and
    ``<out>.json`` (the report). The journal of a bench run goes to ``<out stem>.journal/``.

    ``journal`` may name several journals, one per unit of the design: each unit is identified on its
    own and the twin is their ``population_twin`` (the mean law, and spreads measured over the units).
    """
    import tomli_w

    from tunekit.procedures.apply import load_bench
    from tunekit.recipe import load_recipe
    from tunekit.writing import write_json_atomic, write_text_atomic

    settings = settings or IdentifySettings()
    recipe = load_recipe(recipe_path, list(overrides))
    spec = recipe.component("filter")
    if spec.component.name != "coupling-matrix":
        raise IdentificationError(f"identify: {recipe_path} has [filter] kind = {spec.component.name!r}; identification "
                                  "fits a coupling-matrix screw model, so the recipe needs kind = \"coupling-matrix\"")
    model = spec.build()
    base_table = dict(recipe.data.get("filter", {}))
    out = Path(out)
    report_path = out.with_suffix(".json")
    journals = [] if journal is None else [journal] if isinstance(journal, str | Path) else list(journal)
    if (bench_path is None) == (not journals):
        raise IdentificationError("identify: give --bench BENCH.toml (poke the unit) or --journal DIR (earlier moves), one of them")
    if len(journals) > 1:
        units = []
        for folder in journals:
            try:
                units.append(identify_journal(folder, model, base_table, settings))
            except IdentificationError as exc:
                raise type(exc)(f"{exc} (unit of --journal {folder})") from None
        table, report = population_twin(model, base_table, units, settings)
        result = Identification(table, report, np.stack([u.rates for u in units]).mean(axis=0),
                                np.stack([u.curvatures for u in units]).mean(axis=0),
                                np.stack([u.derivatives for u in units]).mean(axis=0), units[0].centre, units[0].z0)
        report["journals"] = [str(j) for j in journals]
    elif journals:
        result = identify_journal(journals[0], model, base_table, settings)
    else:
        bench = load_bench(bench_path)
        frequencies = model.frequencies_mhz.detach().cpu().double().numpy()
        if hasattr(bench.vna, "use_grid"):
            bench.vna.use_grid(float(frequencies[0]), float(frequencies[-1]), int(frequencies.shape[0]))
        bench.resolve_spec(model.spec)
        journal_folder = out.parent / f"{out.stem}.journal"
        try:
            bench.connect(journal=journal_folder)
            result = identify_bench(bench, model, base_table, settings, console)
        except IdentificationError as exc:
            found = getattr(exc, "identification", None)
            if found is not None:
                write_json_atomic(report_path, {**found.report, "twin_written": False})
            raise
        finally:
            bench.close()
        result.report["journal"] = str(journal_folder)
    data = {k: v for k, v in recipe.data.items() if k not in ("extends",)}
    data["filter"] = result.twin
    data["name"] = f"{recipe.name}-twin"
    r = result.report
    header = (f"# tunekit run {out}   (a twin identified by tunekit identify {recipe_path})\n"
              f"# {r['measurements']} measurements ({r['held_out_measurements']} held out), {r.get('moves', 0)} moves; held-out "
              f"S11 error {r['held_out_s11_rms_error_db']:.3f} dB rms, {r['held_out_s11_max_error_db']:.3f} dB at worst\n")
    write_text_atomic(out, header + tomli_w.dumps(data))
    write_json_atomic(report_path, {**r, "twin_written": True, "twin": str(out)})
    return result
