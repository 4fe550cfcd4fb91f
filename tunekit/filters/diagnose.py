"""``tunekit diagnose SWEEP.s2p RECIPE``: the coupling matrix behind a measured sweep, beside the design.

The extraction itself is ``tunekit.filters.extraction``; this module ties it to a recipe's filter
(design, topology, passband, screw model), turns the fit into what an engineer reads (deviations
that matter, Qu, phase loading, frequency offset, suggested screw moves) and reads Touchstone files.
The command is ``tunekit.commands.diagnose``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import Sweep
from tunekit.filters.extraction import Extraction, NoiseModel, Topology, extract, keep_better

# A sweep must cover at least this share of the passband: less leaves the in-band couplings unseen.
MIN_PASSBAND_COVERAGE = 0.5


class NoReliableFitError(TunekitError):
    """The extraction ran but its model does not explain the sweep (residual above the noise)."""

    exit_code = 1


@dataclass
class Diagnosis:
    """One sweep's diagnosis (plain Python values, ready for JSON).

    Attributes:
        matrix: extracted ``(N+2) x (N+2)`` matrix, rows S, 1..N, L.
        design_matrix: the design's.
        deviations: ``{entry: extracted - design}`` over the topology, largest first.
        q_unloaded: one Qu per resonator.
        phase_loading: ``theta1_rad, tau1_ns, theta2_rad, tau2_ns`` (theta at the centre frequency).
        frequency_offset_mhz: the common shift of the resonances (mean self-coupling deviation).
        fit_error_db: rms dB difference of |S11| and |S21|, model against measurement.
        worst_error_db: the largest dB difference.
        residual_noise_units: rms complex residual in units of the trace noise and the model tolerance.
        reliable: the residual is within the threshold: the model explains the sweep.
        passband_coverage: share of the passband the sweep covers.
        suggested_moves: ``{screw: move}`` in normalised screw units, from the screw model's Jacobian.
        verdict: one sentence: what the residual was judged against and what it says.
        s11_rms_db, s21_rms_db: rms dB difference of |S11| and |S21| over the fit window.
        dispersion: ``{"inter_resonator": d, "port": d}`` coupling slopes across the band, or None.
        start: which start the kept fit came from (``design`` or ``rational``).
        fit_window_mhz: the band the model claims.
    """

    matrix: list[list[float]]
    design_matrix: list[list[float]]
    deviations: dict[str, float]
    q_unloaded: list[float]
    phase_loading: dict[str, float]
    frequency_offset_mhz: float
    fit_error_db: float
    worst_error_db: float
    residual_noise_units: float
    reliable: bool
    passband_coverage: float
    suggested_moves: dict[str, float]
    verdict: str = ""
    s11_rms_db: float = math.nan
    s21_rms_db: float | None = None
    dispersion: dict[str, float] | None = None
    start: str = "design"
    fit_window_mhz: tuple[float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def read_touchstone(path: str | Path) -> Sweep:
    """A 2-port Touchstone file as a one-row ``Sweep`` (complex128, MHz).

    Raises:
        TunekitError: the file is missing, unreadable, or not a 2-port sweep.
    """
    import skrf

    path = Path(path)
    if not path.is_file():
        raise TunekitError(f"sweep {str(path)!r} does not exist; give a 2-port Touchstone file (.s2p)")
    try:
        network = skrf.Network(str(path))
    except Exception as exc:  # scikit-rf raises many kinds on malformed files
        raise TunekitError(f"sweep {str(path)!r} cannot be read as Touchstone by scikit-rf: {type(exc).__name__}: {exc}") from None
    if network.nports not in (1, 2):
        raise TunekitError(
            f"sweep {str(path)!r} has {network.nports} ports; diagnosis reads 2-port sweeps (S11, S21, S22) or 1-port "
            "ones (S11, with --ports 11)")
    f = torch.as_tensor(network.f / 1e6, dtype=torch.float64)
    s = torch.as_tensor(network.s, dtype=torch.complex128)
    if not bool(torch.isfinite(f).all()) or not bool(torch.isfinite(s.real).all() & torch.isfinite(s.imag).all()):
        bad = int((~(torch.isfinite(s.real) & torch.isfinite(s.imag))).reshape(s.shape[0], -1).any(dim=1).nonzero()[0, 0]) \
            if not bool(torch.isfinite(s.real).all() & torch.isfinite(s.imag).all()) else 0
        raise TunekitError(f"sweep {str(path)!r}: point {bad} ({float(f[bad]):g} MHz) holds a NaN or infinite value; "
                           "diagnosis needs finite S-parameters at every point (re-export the sweep)")
    if network.nports == 1:
        return Sweep(f, s[None, :, 0, 0], None, None)
    return Sweep(f, s[None, :, 0, 0], s[None, :, 1, 0], s[None, :, 1, 1])


def passband_coverage(frequencies_mhz: torch.Tensor, passband_mhz: tuple[float, float]) -> float:
    """Share of ``[f1, f2]`` inside the sweep's span."""
    f1, f2 = passband_mhz
    low, high = float(frequencies_mhz.min()), float(frequencies_mhz.max())
    return max(0.0, min(high, f2) - max(low, f1)) / (f2 - f1)


def check_sweep(frequencies_mhz: torch.Tensor, passband_mhz: tuple[float, float], where: str) -> float:
    """The passband coverage of a sweep; refuses one that covers less than half the passband."""
    coverage = passband_coverage(frequencies_mhz, passband_mhz)
    if coverage < MIN_PASSBAND_COVERAGE:
        raise TunekitError(
            f"{where}: the sweep {float(frequencies_mhz.min()):g}-{float(frequencies_mhz.max()):g} MHz covers "
            f"{100 * coverage:.0f} % of the recipe's passband {passband_mhz[0]:g}-{passband_mhz[1]:g} MHz; the "
            f"extraction needs at least {100 * MIN_PASSBAND_COVERAGE:.0f} %. Sweep across the passband, or give the "
            "recipe of the filter this sweep belongs to"
        )
    return coverage


def require_coupling_model(model, where: str):
    """The recipe's filter must carry a design matrix, a frequency plan and a screw model."""
    missing = [name for name in ("design", "plan", "screw_model", "matrix") if not hasattr(model, name)]
    if missing:
        raise TunekitError(
            f"{where}: filter {type(model).__name__} has no coupling-matrix design ({', '.join(missing)} missing); "
            "diagnosis needs a [filter] kind = \"coupling-matrix\" recipe (a preset or an explicit matrix)"
        )
    return model


def screw_jacobian(model, num_units: int = 32) -> torch.Tensor:
    """``(m, N+2, N+2)`` mean change of the matrix per screw unit, at the tuned positions of
    ``num_units`` seeded units (autograd through ``model.matrix(screws, units)``, so it follows
    whatever the screw model is)."""
    cached = getattr(model, "_screw_jacobian", None)
    if cached is not None and cached[0] == num_units:
        return cached[1]
    seeds = torch.arange(num_units, dtype=torch.int64) + 7_000_000
    # A plain dict where the model offers one: building a TensorDict imports tensordict (~1.3 s).
    units = model.unit_fields(seeds) if hasattr(model, "unit_fields") else model.units(seeds)
    tuned = model.tuned_screws(units).detach().to(torch.float64)
    screws = tuned.clone().requires_grad_(True)
    with torch.enable_grad():
        matrix = model.matrix(screws.to(model.dtype), units).to(torch.float64)  # (n, K, K)
        size = matrix.shape[-1]
        rows = []
        flat = matrix.sum(dim=0).reshape(-1)
        for k in range(flat.numel()):
            (grad,) = torch.autograd.grad(flat[k], screws, retain_graph=True, allow_unused=True)
            rows.append(torch.zeros_like(screws[0]) if grad is None else grad.sum(dim=0) / num_units)
    jacobian = torch.stack(rows, dim=1).reshape(-1, size, size).detach()
    try:
        model._screw_jacobian = (num_units, jacobian)  # one per model: a batch of sweeps asks for it per chunk
    except AttributeError:
        pass
    return jacobian


def target_rows(model) -> list[tuple[int, int]]:
    """The matrix entries the screws are meant to set: each screw's own target entry."""
    return [tuple(t) for t in model.screw_model.targets]


def suggested_moves(jacobian: torch.Tensor, targets: list[tuple[int, int]], extracted: torch.Tensor,
                    design: torch.Tensor) -> torch.Tensor:
    """``(n, m)`` screw moves that bring the target entries of ``(n, K, K)`` extracted matrices to the design
    (least squares on ``J dz = M_design - M_extracted`` over the targets)."""
    rows = torch.tensor([i for i, _ in targets])
    cols = torch.tensor([j for _, j in targets])
    j = jacobian[:, rows, cols].T.to(extracted)  # (T, m)
    gap = (design.to(extracted)[rows, cols][None] - extracted[:, rows, cols])  # (n, T)
    return torch.linalg.lstsq(j[None].expand(gap.shape[0], -1, -1), gap[..., None]).solution[..., 0]


def settings_of(noise: NoiseModel | None = None, per_resonator_q: bool = False,
                extra_couplings: list[tuple[int, int]] | None = None, reliable_residual: float = 3.0, **changes):
    """A ``DiagnosisSettings`` from the older keyword arguments (and any of its fields)."""
    from tunekit.settings import DiagnosisSettings

    values: dict[str, Any] = {"per_resonator_q": per_resonator_q, "reliable_residual": reliable_residual, **changes}
    if noise is not None:
        values.update(noise_db=noise.magnitude_db, noise_deg=noise.phase_deg, floor_db=noise.floor_db,
                      model_tolerance=noise.model_error)
    if extra_couplings:
        values["couplings"] = [f"{i}-{j}" for i, j in extra_couplings]
    return DiagnosisSettings(**values)


def coupling_pairs(names: list[str], size: int, where: str = "[diagnosis] couplings") -> list[tuple[int, int]]:
    """``["2-11", "S-L"]`` -> ``[(2, 11), (0, N+1)]`` (rows 0 = source, N+1 = load)."""
    return parse_couplings(",".join(names), size, where)


def diagnose(model, sweep: Sweep, *, noise: NoiseModel | None = None, per_resonator_q: bool = False,
             extra_couplings: list[tuple[int, int]] | None = None, reliable_residual: float = 3.0,
             where: str = "sweep", settings=None, wheres: list[str] | None = None) -> tuple[list[Diagnosis], Extraction]:
    """Extract every row of ``sweep`` against ``model``'s design and describe the result.

    Each row is fitted on its own (batched, but no row's fit or verdict depends on another's): from
    the design and, with ``settings.start`` ``rational`` or ``both``, from a rational fit of the sweep
    (``tunekit.filters.rational``), restarted at random when not reliable; the fit with the smaller
    residual is kept.

    Args:
        model: a coupling-matrix filter (``design``, ``plan``, ``screw_model``, ``matrix``).
        sweep: ``(n, P)`` measured sweeps (S21 and S22 as ``settings.ports`` needs).
        settings: a ``DiagnosisSettings`` (the recipe's ``[diagnosis]`` table with the command's flags);
            the other keywords build one when it is None.
        where: names the sweep in error messages (``wheres``: one name per row).
    """
    settings = settings or settings_of(noise, per_resonator_q, extra_couplings, reliable_residual)
    require_coupling_model(model, where)
    passband = (model.plan.f1_mhz, model.plan.f2_mhz)
    coverage = check_sweep(sweep.frequencies_mhz, passband, where)
    ports = settings.ports.split(",")
    if "21" in ports and sweep.s21 is None:
        raise TunekitError(f"{where}: the sweep carries no S21 (a 1-port file): fit S11 alone with --ports 11, or "
                           "measure a 2-port sweep (.s2p)")
    s21 = sweep.s21 if "21" in ports else None
    s22 = sweep.s22 if "22" in ports else None
    design = torch.as_tensor(model.design, dtype=torch.float64)
    topology = Topology.of_design(model.design, coupling_pairs(settings.couplings, design.shape[0]))
    noise = NoiseModel(settings.noise_db, settings.noise_deg, settings.floor_db, model_error=settings.model_tolerance)
    q0 = float(model.values.get("q_unloaded", math.inf)) if hasattr(model, "values") else math.inf
    common = dict(passband_mhz=passband, design=model.design, q_unloaded=q0, topology=topology,
                  per_resonator_q=settings.per_resonator_q, noise=noise, reliable_residual=settings.reliable_residual,
                  restarts=settings.restarts, dispersion=settings.dispersion, cutoff_mhz=settings.cutoff_mhz,
                  fit_window_mhz=settings.fit_window_mhz)
    f = sweep.frequencies_mhz
    n = sweep.s11.shape[0]
    rational = settings.start in ("rational", "both") and s21 is not None  # the rational fit needs the transmission
    if rational:
        from tunekit.filters.rational import rational_start

        rs = rational_start(f, sweep.s11, s21, s22, passband_mhz=passband, topology=topology,
                            fit_window_mhz=settings.fit_window_mhz)
        result = extract(f, sweep.s11, s21, s22, start=rs.matrix, start_phase=rs.phase, start_loss=rs.loss,
                         **{**common, "restarts": settings.restarts if settings.start == "rational" else 0})
        chosen = torch.ones(n, dtype=torch.long)
    if not rational or settings.start == "both":
        # from the design: every sweep, or (both) the sweeps the rational start left unexplained
        rows = torch.arange(n) if not rational else (~result.reliable).nonzero().flatten()
        if rows.numel() > 0:
            pick = lambda z: None if z is None else z[rows]  # noqa: E731
            design_fit = extract(f, sweep.s11[rows], pick(s21), pick(s22), **common)
            if not rational:
                result, chosen = design_fit, torch.zeros(n, dtype=torch.long)
            else:
                result, took = keep_better(result, rows, design_fit)
                chosen[rows[took]] = 0
    labels = ["design", "rational"]
    moves = suggested_moves(screw_jacobian(model), target_rows(model), result.matrix, design)
    names = topology.names()
    bandwidth = model.plan.bandwidth_mhz
    rms = _window_rms_db(result, sweep, passband, settings.fit_window_mhz, s21 is not None)
    judged = (f"{settings.noise_db:g} dB / {settings.noise_deg:g} deg of trace noise"
              + (f" and a model tolerance of {settings.model_tolerance:g}" if settings.model_tolerance else ""))
    out = []
    for row in range(result.matrix.shape[0]):
        dev = (topology.values(result.matrix[row]) - topology.values(design)).tolist()
        order = sorted(range(len(dev)), key=lambda k: -abs(dev[k]))
        a1, b1, a2, b2 = result.phase[row].tolist()
        to_ns = 1e3 / (4.0 * math.pi * bandwidth)  # b = 4 pi tau BW, BW in MHz -> tau in ns
        diag = torch.diagonal(result.matrix[row] - design)[1:-1]
        residual, reliable = float(result.residual[row]), bool(result.reliable[row])
        verdict = (f"residual {residual:.2f} x ({judged}), threshold {settings.reliable_residual:g}: "
                   + ("the model explains the sweep" if reliable else "the model does not explain the sweep"))
        out.append(Diagnosis(
            matrix=result.matrix[row].tolist(), design_matrix=design.tolist(),
            deviations={names[k]: dev[k] for k in order},
            q_unloaded=result.q_unloaded[row].tolist(),
            phase_loading={"theta1_rad": _wrap(a1 / 2.0), "tau1_ns": b1 * to_ns, "theta2_rad": _wrap(a2 / 2.0), "tau2_ns": b2 * to_ns},
            # resonances sit at lam = -M_kk and dlam/df = 2/BW at f0
            frequency_offset_mhz=float(-diag.mean()) * bandwidth / 2.0,
            fit_error_db=float(result.fit_error_db[row]), worst_error_db=float(result.worst_error_db[row]),
            residual_noise_units=residual, reliable=reliable, passband_coverage=coverage,
            suggested_moves={name: float(v) for name, v in zip(model.screw_names, moves[row].tolist())},
            verdict=verdict, s11_rms_db=float(rms[0][row]), s21_rms_db=None if rms[1] is None else float(rms[1][row]),
            dispersion=None if result.dispersion is None else dict(zip(("inter_resonator", "port"), result.dispersion[row].tolist())),
            start=labels[int(chosen[row])], fit_window_mhz=settings.fit_window_mhz,
        ))
    return out, result


def _window_rms_db(result: Extraction, sweep: Sweep, passband, window, with_s21: bool):
    """``(s11_rms, s21_rms or None)`` ``(n,)``: rms dB difference of model and sweep over the fit window."""
    from tunekit.filters.extraction import measured_response

    f = sweep.frequencies_mhz
    m11, m21, _ = measured_response(result, f, passband)
    inside = torch.ones_like(f, dtype=torch.bool) if window is None else (f >= window[0]) & (f <= window[1])
    db = lambda z: 20.0 * torch.log10(z.abs().clamp_min(1e-12))  # noqa: E731
    rms = lambda a, b: ((db(a) - db(b))[:, inside] ** 2).mean(dim=1).sqrt()  # noqa: E731
    return rms(m11, sweep.s11), (rms(m21, sweep.s21) if with_s21 and sweep.s21 is not None else None)


def _wrap(angle: float) -> float:
    return (angle + math.pi / 2) % math.pi - math.pi / 2  # theta is defined modulo pi (2 theta is the phase)


def plot_fit(sweep: Sweep, fitted: Sweep, spec, path: str | Path, title: str | None = None) -> Path:
    """|S11| and |S21| in dB, measured (solid) against the extracted model (dashed), with the spec mask."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tunekit.filters.base import db
    from tunekit.filters.export import draw_spec_mask, save_db_plot

    f = sweep.frequencies_mhz.cpu().double().numpy()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    for curve, name, colour in ((lambda s: s.s11, "S11", "tab:blue"), (lambda s: s.s21, "S21", "tab:orange")):
        ax.plot(f, db(curve(sweep)).reshape(-1).cpu().numpy(), color=colour, label=f"{name} measured")
        ax.plot(f, db(curve(fitted)).reshape(-1).cpu().numpy(), color="k", linestyle="--", linewidth=0.9,
                label=f"{name} model" if name == "S11" else None)
    if spec is not None:
        draw_spec_mask(ax, spec, linestyle=":")
    return save_db_plot(fig, ax, path, title, fontsize=8)


def model_sweep(result: Extraction, sweep: Sweep, passband_mhz: tuple[float, float]) -> Sweep:
    """The extracted model's measured-plane response on ``sweep``'s frequencies."""
    from tunekit.filters.extraction import measured_response

    s11, s21, s22 = measured_response(result, sweep.frequencies_mhz, passband_mhz)
    return Sweep(sweep.frequencies_mhz, s11, s21, s22)


def parse_couplings(text: str | None, size: int, where: str = "--couplings") -> list[tuple[int, int]]:
    """``"2-11,3-10"`` -> ``[(2, 11), (3, 10)]`` (rows 0 = source, N+1 = load)."""
    if not text:
        return []
    out = []
    for item in text.split(","):
        parts = [{"S": "0", "L": str(size - 1)}.get(p.strip().upper(), p.strip()) for p in item.strip().split("-")]
        try:
            i, j = (int(p) for p in parts)
        except ValueError:
            raise TunekitError(f"{where} {text!r}: {item.strip()!r} is not 'i-j' (resonator numbers 1..{size - 2}, "
                               "0 or S = source, N+1 or L = load), e.g. --couplings 2-11,3-10,S-L") from None
        if not (0 <= i < size and 0 <= j < size) or i == j:
            raise TunekitError(f"{where} {text!r}: {item.strip()!r} is outside rows 0..{size - 1} or a self coupling")
        out.append((min(i, j), max(i, j)))
    return out


def print_diagnosis(console, result: Diagnosis, model, sweep: str, table_class) -> None:
    size = len(result.matrix)
    label = lambda k: "S" if k == 0 else ("L" if k == size - 1 else str(k))  # noqa: E731
    table = table_class(title=f"extracted matrix of {sweep} (design in brackets where they differ by > 1e-3)")
    table.add_column("")
    for k in range(size):
        table.add_column(label(k), justify="right")
    for i in range(size):
        cells = []
        for j in range(size):
            value, ref = result.matrix[i][j], result.design_matrix[i][j]
            cells.append(f"{value:+.4f}" + (f" [{ref:+.3f}]" if abs(value - ref) > 1e-3 else ""))
        table.add_row(label(i), *cells)
    console.print(table)
    top = list(result.deviations.items())[:6]
    console.print("largest deviations: " + ", ".join(f"{k} {v:+.4f}" for k, v in top))
    q = result.q_unloaded
    console.print(f"Qu {np.mean(q):.0f}" + (f" (per resonator {min(q):.0f}-{max(q):.0f})" if max(q) - min(q) > 1 else ""))
    p = result.phase_loading
    console.print(f"phase loading: theta1 {p['theta1_rad']:+.4f} rad, tau1 {p['tau1_ns']:+.4f} ns, "
                  f"theta2 {p['theta2_rad']:+.4f} rad, tau2 {p['tau2_ns']:+.4f} ns; frequency offset "
                  f"{result.frequency_offset_mhz:+.4f} MHz")
    window = "" if result.fit_window_mhz is None else f" over {result.fit_window_mhz[0]:g}-{result.fit_window_mhz[1]:g} MHz"
    s21 = "" if result.s21_rms_db is None else f", S21 {result.s21_rms_db:.3f} dB"
    console.print(f"fit{window}: S11 rms {result.s11_rms_db:.3f} dB{s21}, worst {result.worst_error_db:.3f} dB, passband "
                  f"coverage {100 * result.passband_coverage:.0f} %, from the {result.start} start; "
                  + ("reliable" if result.reliable else "NO RELIABLE FIT") + f" ({result.verdict})")
    if result.dispersion is not None:
        console.print(f"dispersion: couplings x (1 {result.dispersion['inter_resonator']:+.4f} x), port couplings x "
                      f"(1 {result.dispersion['port']:+.4f} x), x = (f - f0) / BW")
    console.print("suggested moves: " + ", ".join(f"{k} {v:+.3f}" for k, v in result.suggested_moves.items()))
