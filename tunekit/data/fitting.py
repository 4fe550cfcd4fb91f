"""Fitting a neural surrogate to a data set: ``tunekit surrogate fit DATASET --out MODEL.pt``.

A seeded split holds out ``validation_fraction`` of the pairs; Adam minimises the mean squared
error of the standardised sweep features (``tunekit.data.surrogate``) on the rest, halving the
learning rate when the validation loss stalls and stopping ``patience`` epochs after its best,
whose weights are kept. The report gives the validation error in dB of S11 over every held-out
point and frequency (mean, 95th percentile, worst), with both curves floored at
``error_floor_db`` (below it the shape of a reflection dip does not matter to any return-loss
spec), and the error of each held-out state's worst in-band return loss, the number the spec
judges.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from tunekit.data.dataset import Dataset, DatasetError, spec_to_dict
from tunekit.data.surrogate import (ACTIVATIONS, FORMAT, FORMAT_VERSION, SurrogateNetwork, features_to_sweep,
                                       sweep_to_features)


@dataclass
class FitSettings:
    """How a surrogate is built and trained.

    Attributes:
        hidden: widths of the hidden layers.
        activation: relu, silu, tanh or gelu.
        target: ``complex`` (real/imag of S, default) or ``db`` (magnitude in dB).
        pca_components: predict this many PCA coefficients instead of every feature; None for all.
        include_s21: also model S21 when the data set has it.
        validation_fraction: share of pairs held out for validation and early stopping.
        max_epochs: upper bound on training epochs.
        patience: stop this many epochs after the best validation loss.
        batch_size: minibatch size, pairs.
        lr: initial Adam learning rate.
        weight_decay: AdamW weight decay.
        seed: seed of the split, the initial weights and the minibatch order.
        db_floor: floor of the ``db`` target, dB.
        error_floor_db: both curves are floored here before the dB error is measured.
        time_limit_s: stop after this many seconds (the best weights so far are kept); None: no limit.
    """

    hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    activation: Literal["relu", "silu", "tanh", "gelu"] = "silu"
    target: Literal["complex", "db"] = "complex"
    pca_components: int | None = None
    include_s21: bool = True
    validation_fraction: float = 0.2
    max_epochs: int = 3000
    patience: int = 150
    batch_size: int = 128
    lr: float = 2e-3
    weight_decay: float = 0.0
    seed: int = 0
    db_floor: float = -80.0
    error_floor_db: float = -40.0
    time_limit_s: float | None = None

    def check(self) -> None:
        problems = []
        if not self.hidden or any(h < 1 for h in self.hidden):
            problems.append(f"hidden {self.hidden}: give one or more positive layer widths")
        if self.activation not in ACTIVATIONS:
            problems.append(f"activation {self.activation!r}: use one of {', '.join(ACTIVATIONS)}")
        if self.target not in ("complex", "db"):
            problems.append(f"target {self.target!r}: use 'complex' or 'db'")
        if not 0 < self.validation_fraction < 1:
            problems.append(f"validation_fraction {self.validation_fraction}: must lie strictly between 0 and 1")
        if self.pca_components is not None and self.pca_components < 1:
            problems.append(f"pca_components {self.pca_components}: must be >= 1 (or none)")
        for key in ("max_epochs", "patience", "batch_size"):
            if getattr(self, key) < 1:
                problems.append(f"{key} {getattr(self, key)}: must be >= 1")
        if not self.lr > 0:
            problems.append(f"lr {self.lr}: must be > 0")
        if problems:
            raise DatasetError("surrogate fit settings: " + "; ".join(problems))


@dataclass
class FitResult:
    """A fitted surrogate, ready to save.

    Attributes:
        network: the trained network (best validation weights).
        settings: the settings it was trained with.
        data: the data set it was fitted on.
        outputs: ``["s11"]`` or ``["s11", "s21"]``.
        feature_mean: ``(F,)`` standardisation offset.
        feature_scale: ``(F,)`` standardisation scale.
        validation_rows: indices of the held-out pairs.
        report: validation errors and training facts.
        history: ``(epoch, train_loss, validation_loss)`` per epoch.
    """

    network: SurrogateNetwork
    settings: FitSettings
    data: Dataset
    outputs: list[str]
    feature_mean: torch.Tensor
    feature_scale: torch.Tensor
    validation_rows: np.ndarray
    report: dict[str, Any]
    history: list[tuple[int, float, float]]

    def predict(self, screws: np.ndarray) -> dict[str, np.ndarray]:
        """``{"s11": (n, P) complex, ...}`` at ``(n, m)`` screw positions of the data set's unit."""
        low = torch.as_tensor(self.data.screw_low, dtype=torch.float32)
        high = torch.as_tensor(self.data.screw_high, dtype=torch.float32)
        x = (torch.as_tensor(screws, dtype=torch.float32) - (high + low) / 2) / ((high - low) / 2)
        with torch.no_grad():
            features = self.network.cpu()(x)
        out = features_to_sweep(features, self.feature_mean, self.feature_scale, self.settings.target, self.outputs,
                                self.data.num_points)
        return {k: v.numpy().astype(np.complex128) for k, v in out.items()}

    def save(self, path: str | Path) -> Path:
        """Write the surrogate file atomically (module docs of ``tunekit.data.surrogate``)."""
        import tunekit

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        data = self.data
        tuned = data.extra.get("tuned_screws")
        pca = self.network.pca_basis
        payload = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "tunekit_version": tunekit.__version__,
            "num_screws": data.num_screws, "screw_names": list(data.screw_names),
            "screw_low": torch.as_tensor(data.screw_low, dtype=torch.float64),
            "screw_high": torch.as_tensor(data.screw_high, dtype=torch.float64), "screw_unit": data.screw_unit,
            "frequencies_mhz": torch.as_tensor(data.frequencies_mhz, dtype=torch.float64),
            "spec": spec_to_dict(data.spec), "tuned_screws": tuned, "target": self.settings.target,
            "outputs": list(self.outputs), "db_floor": self.settings.db_floor,
            "architecture": {"hidden": list(self.settings.hidden), "activation": self.settings.activation,
                             "in_features": data.num_screws, "out_features": int(self.feature_mean.shape[0])},
            "state_dict": {k: v.detach().cpu() for k, v in self.network.state_dict().items()},
            "feature_mean": self.feature_mean.detach().cpu(), "feature_scale": self.feature_scale.detach().cpu(),
            "pca_basis": pca.detach().cpu() if pca.numel() else None,
            "validation": self.report, "settings": asdict(self.settings),
            "dataset": {"path": str(data.path or ""), "source": data.source, "source_path": data.source_path,
                        "num_pairs": data.num_pairs, "created_utc": data.created_utc},
        }
        temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            torch.save(payload, temporary)
            os.replace(temporary, path)
        finally:
            temporary.unlink(missing_ok=True)
        return path

    def plot(self, path: str | Path, curves: int = 4) -> Path:
        """Predicted vs held-out S11 (dB): the held-out states at the median, 90th percentile and worst error."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        data = self.data
        rows = self.validation_rows
        predicted = self.predict(data.screws[rows])["s11"]
        floor = self.settings.error_floor_db
        true_db = np.maximum(_db(data.s11[rows]), floor)
        pred_db = np.maximum(_db(predicted), floor)
        per_curve = np.abs(true_db - pred_db).mean(axis=1)
        order = np.argsort(per_curve)
        picks = [order[int(q * (len(order) - 1))] for q in np.linspace(0.5, 1.0, curves)]
        columns = 2
        fig, axes = plt.subplots(math.ceil(len(picks) / columns), columns, figsize=(10, 3.2 * math.ceil(len(picks) / columns)),
                                 squeeze=False, sharex=True)
        f = data.frequencies_mhz
        for ax, i in zip(axes.flat, picks):
            ax.plot(f, _db(data.s11[rows[i]]), label="held-out data", color="black", lw=1.2)
            ax.plot(f, _db(predicted[i]), label="surrogate", color="tab:orange", lw=1.0, ls="--")
            if data.spec is not None:
                f1, f2 = data.spec.passband_mhz
                ax.axvspan(f1, f2, color="tab:green", alpha=0.08)
                ax.hlines(-data.spec.return_loss_db, f1, f2, color="tab:green", lw=1)
            rank = int(np.searchsorted(np.sort(per_curve), per_curve[i], side="right"))
            ax.set_title(f"pair {int(rows[i])}: mean |error| {per_curve[i]:.2f} dB (rank {rank}/{len(rows)})", fontsize=9)
            ax.set_ylabel("S11 (dB)")
            ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("frequency (MHz)")
        axes.flat[0].legend(fontsize=8)
        for ax in list(axes.flat)[len(picks):]:
            ax.set_visible(False)
        r = self.report
        fig.suptitle(f"surrogate vs held-out data: S11 error mean {r['s11_db_error_mean']:.2f} dB, p95 "
                     f"{r['s11_db_error_p95']:.2f} dB, worst {r['s11_db_error_worst']:.2f} dB", fontsize=10)
        fig.tight_layout()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path


def _db(s: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(np.abs(s), 1e-15))


def split_rows(num_pairs: int, validation_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded ``(train_rows, validation_rows)``; at least one pair on each side."""
    order = np.random.default_rng([seed, 7919]).permutation(num_pairs)
    num_val = min(num_pairs - 1, max(1, round(validation_fraction * num_pairs)))
    return np.sort(order[num_val:]), np.sort(order[:num_val])


def fit_surrogate(data: Dataset, settings: FitSettings | None = None, device: str = "cpu",
                  progress=None) -> FitResult:
    """Fit a surrogate to ``data``; ``progress(epoch, train_loss, validation_loss, best)`` is called per epoch."""
    settings = settings or FitSettings()
    settings.check()
    where = f"data set {str(data.path)!r}" if data.path else "data set"
    if data.num_pairs < 4:
        raise DatasetError(f"{where} has {data.num_pairs} pairs; a surrogate needs at least 4 (a few hundred to be useful)")
    outputs = ["s11", "s21"] if settings.include_s21 and data.s21 is not None else ["s11"]
    arrays = {"s11": torch.as_tensor(data.s11), "s21": None if data.s21 is None else torch.as_tensor(data.s21)}
    raw = sweep_to_features(arrays, settings.target, outputs, settings.db_floor).double()
    train_rows, val_rows = split_rows(data.num_pairs, settings.validation_fraction, settings.seed)
    mean = raw[train_rows].mean(dim=0)
    std = raw[train_rows].std(dim=0) if len(train_rows) > 1 else torch.ones_like(mean)
    scale = std.clamp_min(1e-3 * float(std.max()) + 1e-12)
    features = ((raw - mean) / scale).float()
    low, high = (torch.as_tensor(a, dtype=torch.float64) for a in (data.screw_low, data.screw_high))
    inputs = ((torch.as_tensor(data.screws) - (high + low) / 2) / ((high - low) / 2)).float()

    pca = None
    if settings.pca_components is not None:
        k = min(settings.pca_components, len(train_rows), features.shape[1])
        _, _, vh = torch.linalg.svd(features[train_rows], full_matrices=False)
        pca = vh[:k].contiguous()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed)
        network = SurrogateNetwork(data.num_screws, features.shape[1], list(settings.hidden), settings.activation, pca)
    network.to(device)
    x_train, y_train = inputs[train_rows].to(device), features[train_rows].to(device)
    x_val, y_val = inputs[val_rows].to(device), features[val_rows].to(device)
    optimiser = torch.optim.AdamW(network.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    plateau = max(5, settings.patience // 4)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimiser, factor=0.5, patience=plateau, min_lr=settings.lr * 1e-3)
    generator = torch.Generator().manual_seed(settings.seed)
    best_loss, best_epoch, best_state = math.inf, 0, None
    history: list[tuple[int, float, float]] = []
    started = time.monotonic()
    batch = min(settings.batch_size, len(train_rows))
    epoch = 0
    for epoch in range(1, settings.max_epochs + 1):
        network.train()
        order = torch.randperm(len(train_rows), generator=generator).to(device)
        total = 0.0
        for start in range(0, len(train_rows), batch):
            idx = order[start : start + batch]
            loss = torch.mean((network(x_train[idx]) - y_train[idx]) ** 2)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * idx.shape[0]
        network.eval()
        with torch.no_grad():
            val_loss = float(torch.mean((network(x_val) - y_val) ** 2))
        scheduler.step(val_loss)
        history.append((epoch, total / len(train_rows), val_loss))
        if val_loss < best_loss:
            best_loss, best_epoch = val_loss, epoch
            best_state = {k: v.detach().clone() for k, v in network.state_dict().items()}
        if progress is not None:
            progress(epoch, total / len(train_rows), val_loss, best_loss)
        if epoch - best_epoch >= settings.patience:
            break
        if settings.time_limit_s is not None and time.monotonic() - started > settings.time_limit_s:
            break
    network.load_state_dict(best_state)
    network.cpu().eval()
    result = FitResult(network, settings, data, outputs, mean.float(), scale.float(), val_rows, {}, history)
    result.report = validation_report(result, data.subset(val_rows))
    result.report.update(num_train=int(len(train_rows)), num_validation=int(len(val_rows)), epochs=epoch,
                         best_epoch=best_epoch, validation_loss=best_loss, seconds=round(time.monotonic() - started, 2),
                         stopped="patience" if epoch - best_epoch >= settings.patience else
                         ("max_epochs" if epoch == settings.max_epochs else "time_limit"))
    return result


def validation_report(result: FitResult, held_out: Dataset) -> dict[str, Any]:
    """dB errors of the surrogate on ``held_out`` pairs (module docstring)."""
    floor = result.settings.error_floor_db
    predicted = result.predict(held_out.screws)
    error = np.abs(np.maximum(_db(predicted["s11"]), floor) - np.maximum(_db(held_out.s11), floor))
    report: dict[str, Any] = {
        "error_floor_db": floor,
        "s11_db_error_mean": float(error.mean()),
        "s11_db_error_p95": float(np.percentile(error, 95)),
        "s11_db_error_worst": float(error.max()),
    }
    if "s21" in predicted and held_out.s21 is not None:
        e21 = np.abs(np.maximum(_db(predicted["s21"]), -80.0) - np.maximum(_db(held_out.s21), -80.0))
        report.update(s21_db_error_mean=float(e21.mean()), s21_db_error_p95=float(np.percentile(e21, 95)))
    if held_out.spec is not None:
        f1, f2 = held_out.spec.passband_mhz
        band = (held_out.frequencies_mhz >= f1) & (held_out.frequencies_mhz <= f2)
        if band.any():
            rl_true = -_db(held_out.s11[:, band]).max(axis=1)
            rl_pred = -_db(predicted["s11"][:, band]).max(axis=1)
            e = np.abs(rl_true - rl_pred)
            report.update(worst_return_loss_error_db_mean=float(e.mean()),
                          worst_return_loss_error_db_p95=float(np.percentile(e, 95)))
    return report
