"""Writing a simulated sweep where an RF engineer can open it: Touchstone files and plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import Spec, Sweep, db


def _one(sweep: Sweep, index: int) -> Sweep:
    if sweep.s11.ndim == 1:
        return sweep
    return sweep[index : index + 1]


def _require_float64(sweep: Sweep, what: str) -> None:
    """A float32 sweep carries 723.15997 for 723.16 MHz and breaks |S11|^2 + |S21|^2 <= 1 by ~1e-6."""
    if sweep.frequencies_mhz.dtype != torch.float64 or sweep.s11.dtype != torch.complex128:
        raise TunekitError(
            f"{what}: the sweep is {sweep.frequencies_mhz.dtype} / {sweep.s11.dtype}, but files are written from "
            "float64 sweeps only (exact frequencies, power conserved to machine precision); build the filter "
            "with dtype = \"float64\" (the response command does)"
        )


def write_touchstone(sweep: Sweep, path: str | Path, index: int = 0, name: str | None = None, *,
                     positions=None, screw_names: list[str] | None = None, comment: str = "") -> Path:
    """Write one unit of a float64 ``sweep`` as Touchstone through scikit-rf (50 ohm reference, MHz, RI).

    Frequencies and S-parameters are written at full float64 precision, so a file read back gives
    the sweep's frequencies exactly and a lossless filter's ``|S11|^2 + |S21|^2 = 1`` to ~1e-15.

    A sweep with S21 gives a reciprocal two-port ``.s2p`` (S12 = S21; S22 = S11 where the sweep has
    no S22, as a VNA reading S11 and S21 only, and the file says so); one with S11 only a ``.s1p``.
    The suffix of ``path`` is replaced by the right one. With ``positions`` the file starts with
    ``! Parameters = {R1=0.25; R2=-1.5}``, which ``tunekit dataset import`` reads as CST exports.

    Args:
        sweep: ``(n, P)`` sweep (or unbatched ``(P,)``).
        path: file to write.
        index: which of the n units.
        name: network name written in the file (default: the file stem).
        positions: ``(m,)`` screw positions of this sweep, written as the Parameters comment.
        screw_names: names of those screws (default ``screw0``, ``screw1``, ...).
        comment: a further comment line.

    Returns:
        The path written.
    """
    import skrf

    _require_float64(sweep, f"Touchstone {path}")
    one = _one(sweep, index)
    f_mhz = one.frequencies_mhz.detach().cpu().double().numpy()
    s11 = one.s11.detach().cpu().reshape(-1).numpy().astype(complex)
    if one.s21 is None:
        s = s11[:, None, None]
    else:
        s21 = one.s21.detach().cpu().reshape(-1).numpy().astype(complex)
        s22 = s11 if one.s22 is None else one.s22.detach().cpu().reshape(-1).numpy().astype(complex)
        s = np.empty((len(f_mhz), 2, 2), dtype=complex)
        s[:, 0, 0], s[:, 1, 0], s[:, 0, 1], s[:, 1, 1] = s11, s21, s21, s22
    path = Path(path).with_suffix(f".s{s.shape[1]}p")
    path.parent.mkdir(parents=True, exist_ok=True)
    network = skrf.Network(frequency=skrf.Frequency.from_f(f_mhz, unit="mhz"), s=s, name=name or path.stem)
    lines = []
    if positions is not None:
        names = screw_names or [f"screw{i}" for i in range(len(positions))]
        lines.append("Parameters = {" + "; ".join(f"{n}={float(p):.6f}" for n, p in zip(names, positions)) + "}")
    if comment:
        lines.append(comment)
    if one.s21 is not None and one.s22 is None:
        lines.append("S22 is not known: it is written as S11, S12 as S21 (reciprocal)")
    if lines:
        network.comments = "\n".join(lines)
    network.write_touchstone(str(path))
    return path


def save_db_plot(fig, ax, path: str | Path, title: str | None = None, fontsize: float | None = None) -> Path:
    """Label a dB-versus-frequency plot (floor -120 dB, top 2 dB), write it to ``path``, close it."""
    ax.set_xlabel("frequency (MHz)")
    ax.set_ylabel("dB")
    ax.set_ylim(bottom=max(ax.get_ylim()[0], -120.0), top=2.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=fontsize)
    if title:
        ax.set_title(title, fontsize=None if fontsize is None else fontsize + 1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def draw_spec_mask(ax, spec, linestyle: str = "--") -> None:
    """Shade the passband and draw the spec lines (return loss, insertion loss, rejection masks), dB."""
    f1, f2 = spec.passband_mhz
    ax.axvspan(f1, f2, color="0.92", zorder=0)
    ax.hlines(-spec.return_loss_db, f1, f2, colors="tab:red", linestyles=linestyle, label=f"RL {spec.return_loss_db:g} dB")
    if spec.insertion_loss_db is not None:
        ax.hlines(-spec.insertion_loss_db, f1, f2, colors="tab:green", linestyles=linestyle,
                  label=f"IL {spec.insertion_loss_db:g} dB")
    for i, mask in enumerate(spec.rejection):
        ax.hlines(-mask.rejection_db, mask.start_mhz, mask.stop_mhz, colors="tab:purple", linestyles=linestyle,
                  label="rejection" if i == 0 else None)


def plot_response(sweep: Sweep, spec: Spec | None, path: str | Path, index: int = 0, title: str | None = None) -> Path:
    """Plot |S11| and |S21| in dB of one unit of a float64 sweep with the spec mask; PNG/PDF/SVG by suffix.

    The return-loss line spans the passband; rejection masks are drawn as ceilings on |S21| and
    the insertion-loss floor as a line under the passband.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _require_float64(sweep, f"plot {path}")
    one = _one(sweep, index)
    f = one.frequencies_mhz.detach().cpu().double().numpy()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    ax.plot(f, db(one.s11).detach().cpu().reshape(-1).numpy(), label="S11", color="tab:blue")
    if one.s21 is not None:
        ax.plot(f, db(one.s21).detach().cpu().reshape(-1).numpy(), label="S21", color="tab:orange")
    if spec is not None:
        draw_spec_mask(ax, spec)
    return save_db_plot(fig, ax, path, title)
