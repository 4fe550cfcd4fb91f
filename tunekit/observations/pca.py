"""The paper's state: S11 (dB) over a window, compressed by PCA fitted on curves from random screws."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Sweep
from tunekit.observations.base import Observation
from tunekit.observations.params import PCAParams
from tunekit.observations.window import Window, resolve_window
from tunekit.registry import validate_params

if TYPE_CHECKING:
    from tensordict import TensorDict


class PCA(Observation):
    """Principal components of the S11 dB curve (Wang & Ou 2022 use 20).

    ``setup`` samples ``num_samples`` screw states uniformly over each screw's range on the training
    units, measures them and fits the basis; ``state_dict()`` holds the fit (mean, components,
    scale, window frequencies) so a run folder can store it and evaluation or transfer reuse it
    via ``load_state_dict`` instead of refitting. Component signs are fixed (largest entry
    positive), so the same samples give the same features.

    Keyword parameters: the fields of ``PCAParams`` (``tunekit list observation`` shows them).
    """

    Params = PCAParams

    def __init__(self, **params: Any):
        p = validate_params(PCAParams, params, self.key)
        n_components, num_samples = p.n_components, p.num_samples
        if n_components < 1:
            raise TunekitError(f"{self.key}.n_components = {n_components}: must be at least 1")
        if num_samples < 2:
            raise TunekitError(f"{self.key}.num_samples = {num_samples}: must be at least 2")
        self.n_components = n_components
        self.num_samples = num_samples
        self.window_name = p.window
        self.window_mhz = p.window_mhz
        self.window_fraction = p.window_fraction
        self.whiten = p.whiten
        self.dim = n_components
        self.window: Window | None = None
        self.mean: torch.Tensor | None = None  # (W,)
        self.components: torch.Tensor | None = None  # (k, W)
        self.scale: torch.Tensor | None = None  # (k,)
        self.explained_variance_ratio: torch.Tensor | None = None  # (k,)
        self.frequencies_mhz: torch.Tensor | None = None  # (W,) window frequencies of the fit
        self._projection: torch.Tensor | None = None  # (W, k) components.T / scale, in the sweep dtype

    @property
    def fitted(self) -> bool:
        return self.components is not None

    def _resolve(self, frequencies_mhz: torch.Tensor, spec) -> Window:
        window = resolve_window(
            frequencies_mhz, spec, self.key, self.window_name, self.window_mhz, self.window_fraction
        )
        if self.n_components > window.num_points:
            raise TunekitError(
                f"{self.key}.n_components = {self.n_components} is more than the {window.num_points} sweep points "
                f"in the window ({window.start_mhz:g}-{window.stop_mhz:g} MHz); use at most {window.num_points} "
                "components or a wider window"
            )
        return window

    def setup(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> None:
        self.window = self._resolve(filter_model.frequencies_mhz, filter_model.spec)
        if self.n_components > self.num_samples:
            raise TunekitError(
                f"{self.key}.n_components = {self.n_components} is more than {self.key}.num_samples = "
                f"{self.num_samples}; a basis needs at least as many sampled curves as components"
            )
        if self.fitted:
            self._check_fit(filter_model.frequencies_mhz)
        else:
            self.fit(self._sample_curves(filter_model, units, generator), filter_model.frequencies_mhz)
        self._projection = None

    def _sample_curves(self, filter_model: FilterModel, units: TensorDict, generator: torch.Generator) -> torch.Tensor:
        """``(num_samples, W)`` S11 dB at uniformly random screws, cycling over ``units``."""
        m, dev, dtype = filter_model.num_screws, filter_model.device, filter_model.dtype
        low = filter_model.screw_low.to(dev, dtype)
        high = filter_model.screw_high.to(dev, dtype)
        u = torch.rand(self.num_samples, m, generator=generator, device=generator.device, dtype=dtype).to(dev)
        screws = low + (high - low) * u
        which = torch.arange(self.num_samples, device=dev) % units.batch_size[0]
        curves = []
        for chunk in torch.arange(self.num_samples, device=dev).split(4096):
            sweep = filter_model.measure(screws[chunk], units[which[chunk]])
            curves.append(sweep.s11_db()[:, self.window.index])
        return torch.cat(curves)

    def fit(self, curves: torch.Tensor, frequencies_mhz: torch.Tensor) -> None:
        """Fit the basis on ``(N, W)`` S11 dB curves over the window.

        Args:
            curves: sampled curves, one row each, on the window's points.
            frequencies_mhz: ``(P,)`` sweep frequencies (the window picks its points from them).
        """
        if self.window is None:
            self.window = self._resolve(frequencies_mhz, None)
        if curves.shape[1] != self.window.num_points:
            raise ValueError(f"curves have {curves.shape[1]} points, the window {self.window.num_points}")
        if self.n_components > curves.shape[0]:
            raise TunekitError(
                f"{self.key}.n_components = {self.n_components} is more than the {curves.shape[0]} curves to fit on "
                f"({self.key}.num_samples); a basis needs at least as many curves as components"
            )
        x = curves.detach().to(torch.float64)
        mean = x.mean(dim=0)
        _, s, vh = torch.linalg.svd(x - mean, full_matrices=False)
        k = self.n_components
        components = vh[:k]
        # SVD leaves each component's sign free; pin it so refits give identical features.
        pivot = components.abs().argmax(dim=1)
        sign = torch.sign(components.gather(1, pivot[:, None])).squeeze(1)
        components = components * torch.where(sign == 0, 1.0, sign)[:, None]
        variance = s**2 / max(x.shape[0] - 1, 1)
        std = variance[:k].sqrt()
        self.mean = mean
        self.components = components
        self.scale = torch.where(std > 1e-12, std, torch.ones_like(std)) if self.whiten else torch.ones_like(std)
        self.explained_variance_ratio = variance[:k] / variance.sum().clamp_min(1e-300)
        self.frequencies_mhz = frequencies_mhz.detach().to(torch.float64)[self.window.index.to(frequencies_mhz.device)].cpu()
        self._projection = None

    def _check_fit(self, frequencies_mhz: torch.Tensor) -> None:
        f = frequencies_mhz.detach().to("cpu", torch.float64)[self.window.index.cpu()]
        if self.frequencies_mhz.shape != f.shape or not torch.allclose(self.frequencies_mhz.to(f), f, rtol=0, atol=1e-6):
            raise TunekitError(
                f"{self.key}: the stored PCA basis was fitted on {self.frequencies_mhz.numel()} points "
                f"({float(self.frequencies_mhz[0]):g}-{float(self.frequencies_mhz[-1]):g} MHz), but this filter's window has "
                f"{f.numel()} points ({float(f[0]):g}-{float(f[-1]):g} MHz); refit, or use the filter it was fitted on"
            )

    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        if not self.fitted:
            raise TunekitError(f"{self.key}: the PCA basis is not fitted; the environment fits it in setup()")
        y = sweep.s11_db()
        if self._projection is None or self._projection.device != y.device or self._projection.dtype != y.dtype:
            self._projection = (self.components.T / self.scale).to(y.device, y.dtype)
            self._offset = (self.mean @ self.components.T / self.scale).to(y.device, y.dtype)
            self._index = self.window.index.to(y.device)
        if self._index.numel() != y.shape[1]:
            y = y.index_select(1, self._index)
        return y @ self._projection - self._offset

    def inverse(self, features: torch.Tensor) -> torch.Tensor:
        """``(n, W)`` S11 dB curves that the ``(n, k)`` features stand for (the PCA reconstruction)."""
        c = self.components.to(features.device, torch.float64)
        f = features.to(torch.float64) * self.scale.to(features.device)
        return f @ c + self.mean.to(features.device)

    def state_dict(self) -> dict[str, Any]:
        if not self.fitted:
            raise TunekitError(f"{self.key}: the PCA basis is not fitted yet, so there is nothing to save")
        return {
            "kind": "pca",
            "n_components": self.n_components,
            "whiten": self.whiten,
            "window_index": self.window.index.cpu(),
            "frequencies_mhz": self.frequencies_mhz.cpu(),
            "mean": self.mean.cpu(),
            "components": self.components.cpu(),
            "scale": self.scale.cpu(),
            "explained_variance_ratio": self.explained_variance_ratio.cpu(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        missing = {"mean", "components", "scale", "frequencies_mhz", "window_index"} - set(state)
        if missing:
            raise TunekitError(f"{self.key}: stored PCA state lacks {sorted(missing)}; was it saved by a PCA observation?")
        components = torch.as_tensor(state["components"], dtype=torch.float64)
        if components.shape[0] != self.n_components:
            raise TunekitError(
                f"{self.key}.n_components = {self.n_components}, but the stored basis has {components.shape[0]} components"
            )
        self.components = components
        self.mean = torch.as_tensor(state["mean"], dtype=torch.float64)
        self.scale = torch.as_tensor(state["scale"], dtype=torch.float64)
        self.frequencies_mhz = torch.as_tensor(state["frequencies_mhz"], dtype=torch.float64)
        self.explained_variance_ratio = torch.as_tensor(
            state.get("explained_variance_ratio", torch.full((self.n_components,), float("nan"))), dtype=torch.float64
        )
        index = torch.as_tensor(state["window_index"], dtype=torch.int64)
        f = self.frequencies_mhz
        self.window = Window(float(f[0]), float(f[-1]), index)
        self._projection = None
