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
from tunekit.filters.extraction import Extraction, NoiseModel, Topology, extract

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
        residual_noise_units: rms complex residual in units of the trace noise.
        reliable: the residual is within the noise threshold.
        passband_coverage: share of the passband the sweep covers.
        suggested_moves: ``{screw: move}`` in normalised screw units, from the screw model's Jacobian.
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
    if network.nports != 2:
        raise TunekitError(
            f"sweep {str(path)!r} has {network.nports} port(s); the extraction needs a 2-port sweep (S11, S21, S22): "
            "S11 alone does not determine the coupling matrix. Measure or export both ports (.s2p)"
        )
    f = torch.as_tensor(network.f / 1e6, dtype=torch.float64)
    s = torch.as_tensor(network.s, dtype=torch.complex128)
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
    units = model.units(torch.arange(num_units, dtype=torch.int64) + 7_000_000)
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
    return torch.stack(rows, dim=1).reshape(-1, size, size).detach()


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


def diagnose(model, sweep: Sweep, *, noise: NoiseModel | None = None, per_resonator_q: bool = False,
             extra_couplings: list[tuple[int, int]] | None = None, reliable_residual: float = 3.0,
             where: str = "sweep") -> tuple[list[Diagnosis], Extraction]:
    """Extract every row of ``sweep`` against ``model``'s design and describe the result.

    Args:
        model: a coupling-matrix filter (``design``, ``plan``, ``screw_model``, ``matrix``).
        sweep: ``(n, P)`` measured sweeps with S21 (and S22 if measured).
        noise: trace noise the residual is judged against.
        per_resonator_q: fit one Qu per resonator.
        extra_couplings: couplings to fit beyond the design's non-zero ones, ``(i, j)`` rows 0 = S.
        reliable_residual: noise units above which a fit is "no reliable fit".
        where: names the sweep in error messages.
    """
    require_coupling_model(model, where)
    passband = (model.plan.f1_mhz, model.plan.f2_mhz)
    coverage = check_sweep(sweep.frequencies_mhz, passband, where)
    if sweep.s21 is None:
        raise TunekitError(f"{where}: the sweep carries no S21; the extraction needs a 2-port sweep (.s2p)")
    design = torch.as_tensor(model.design, dtype=torch.float64)
    topology = Topology.of_design(model.design, extra_couplings)
    q0 = float(model.values.get("q_unloaded", math.inf)) if hasattr(model, "values") else math.inf
    result = extract(sweep.frequencies_mhz, sweep.s11, sweep.s21, sweep.s22, passband_mhz=passband, design=model.design,
                     q_unloaded=q0, topology=topology, per_resonator_q=per_resonator_q, noise=noise,
                     reliable_residual=reliable_residual)
    moves = suggested_moves(screw_jacobian(model), target_rows(model), result.matrix, design)
    names = topology.names()
    bandwidth = model.plan.bandwidth_mhz
    out = []
    for row in range(result.matrix.shape[0]):
        dev = (topology.values(result.matrix[row]) - topology.values(design)).tolist()
        order = sorted(range(len(dev)), key=lambda k: -abs(dev[k]))
        a1, b1, a2, b2 = result.phase[row].tolist()
        to_ns = 1e3 / (4.0 * math.pi * bandwidth)  # b = 4 pi tau BW, BW in MHz -> tau in ns
        diag = torch.diagonal(result.matrix[row] - design)[1:-1]
        out.append(Diagnosis(
            matrix=result.matrix[row].tolist(), design_matrix=design.tolist(),
            deviations={names[k]: dev[k] for k in order},
            q_unloaded=result.q_unloaded[row].tolist(),
            phase_loading={"theta1_rad": _wrap(a1 / 2.0), "tau1_ns": b1 * to_ns, "theta2_rad": _wrap(a2 / 2.0), "tau2_ns": b2 * to_ns},
            # resonances sit at lam = -M_kk and dlam/df = 2/BW at f0
            frequency_offset_mhz=float(-diag.mean()) * bandwidth / 2.0,
            fit_error_db=float(result.fit_error_db[row]), worst_error_db=float(result.worst_error_db[row]),
            residual_noise_units=float(result.residual[row]), reliable=bool(result.reliable[row]),
            passband_coverage=coverage,
            suggested_moves={name: float(v) for name, v in zip(model.screw_names, moves[row].tolist())},
        ))
    return out, result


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


def parse_couplings(text: str | None, size: int) -> list[tuple[int, int]]:
    if not text:
        return []
    out = []
    for item in text.split(","):
        parts = item.strip().split("-")
        try:
            i, j = (int(p) for p in parts)
        except ValueError:
            raise TunekitError(f"--couplings {text!r}: {item.strip()!r} is not 'i-j' (resonator numbers 1..{size - 2}, "
                               "0 = source, N+1 = load), e.g. --couplings 2-11,3-10") from None
        if not (0 <= i < size and 0 <= j < size) or i == j:
            raise TunekitError(f"--couplings {text!r}: {item.strip()!r} is outside rows 0..{size - 1} or a self coupling")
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
    console.print(f"fit: rms {result.fit_error_db:.3f} dB, worst {result.worst_error_db:.3f} dB, residual "
                  f"{result.residual_noise_units:.2f} x noise, passband coverage {100 * result.passband_coverage:.0f} %: "
                  + ("reliable" if result.reliable else "NO RELIABLE FIT"))
    console.print("suggested moves: " + ", ".join(f"{k} {v:+.3f}" for k, v in result.suggested_moves.items()))
