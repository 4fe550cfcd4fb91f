"""``surrogate``: a neural network fitted to measured pairs stands in for the filter.

The paper trained its agent on such a model (an MLP fitted to 2400 robot-measured pairs). The
network maps screw positions, scaled to [-1, 1] over the data set's screw range, to the sweep:

- ``target = "complex"`` (default): real and imaginary parts of S11 (and S21). S(z) is a smooth,
  rational function of the screws in these coordinates, while 20 log10|S11| has a logarithmic
  dip at every reflection zero (-40 dB one step, -25 dB the next): a small complex error there is
  a large dB error where the spec does not look, and fitting dB wastes capacity on those dips.
  Complex targets also keep the phase and give S21 consistently.
- ``target = "db"``: |S11| (and |S21|) in dB, floored at ``db_floor``; the phase is lost. The
  choice for magnitude-only data (a CSV of dB values).

Optionally the network predicts ``pca_components`` coefficients of a PCA basis fitted on the
training curves (the paper compressed S11 to 20 PCA features). Fitting lives in
``tunekit.data.fitting`` (``tunekit surrogate fit``); this module holds the network, the file
format and the filter model that a recipe loads::

    [filter]
    kind = "surrogate"
    path = "models/paper-4-surrogate.pt"

File (``torch.save`` of a dict, read with ``weights_only=True``): ``format = "tunekit-surrogate"``,
``format_version``, ``tunekit_version``, ``num_screws``, ``screw_names``, ``screw_low``,
``screw_high``, ``screw_unit``, ``frequencies_mhz``, ``spec``, ``tuned_screws`` (or None),
``target``, ``outputs`` (``["s11"]`` or ``["s11", "s21"]``), ``db_floor``, ``architecture``
(``hidden``, ``activation``, ``in_features``, ``out_features``), ``state_dict``, ``feature_mean``,
``feature_scale``, ``pca_basis`` (or None), ``validation`` (the fit report), ``dataset``
(provenance of the training set).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn

from tunekit.errors import TunekitError
from tunekit.safety import UnsafeFileError, load_tensors
from tunekit.filters.base import FilterModel, Spec, Sweep
from tunekit.data.dataset import spec_from_dict
from tunekit.data.params import SurrogateParams
from tunekit.filters.params import keyword_values

FORMAT = "tunekit-surrogate"
FORMAT_VERSION = 1
ACTIVATIONS = {"relu": nn.ReLU, "silu": nn.SiLU, "tanh": nn.Tanh, "gelu": nn.GELU}


class SurrogateFileError(TunekitError):
    """A surrogate model file that cannot be used: wrong format, version or screw count."""


class SurrogateNetwork(nn.Module):
    """MLP from ``(n, m)`` scaled screws to ``(n, F)`` standardised sweep features.

    With a PCA basis ``(K, F)`` the last layer has K outputs and the features are their
    combination; the basis is a buffer, fixed after fitting.
    """

    def __init__(self, in_features: int, out_features: int, hidden: list[int], activation: str,
                 pca_basis: torch.Tensor | None = None):
        super().__init__()
        layers: list[nn.Module] = []
        width = in_features
        for size in hidden:
            layers += [nn.Linear(width, size), ACTIVATIONS[activation]()]
            width = size
        head = out_features if pca_basis is None else pca_basis.shape[0]
        layers.append(nn.Linear(width, head))
        self.body = nn.Sequential(*layers)
        self.register_buffer("pca_basis", pca_basis if pca_basis is not None else torch.empty(0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        return y @ self.pca_basis if self.pca_basis.numel() else y


def features_to_sweep(features: torch.Tensor, mean: torch.Tensor, scale: torch.Tensor, target: str,
                      outputs: list[str], num_points: int) -> dict[str, torch.Tensor]:
    """Standardised ``(n, F)`` features -> ``{"s11": (n, P) complex, "s21": ...}``."""
    raw = features * scale + mean
    out: dict[str, torch.Tensor] = {}
    per = 2 * num_points if target == "complex" else num_points
    for i, name in enumerate(outputs):
        block = raw[:, i * per : (i + 1) * per]
        if target == "complex":
            out[name] = torch.complex(block[:, :num_points], block[:, num_points:])
        else:
            out[name] = torch.complex(10.0 ** (block / 20.0), torch.zeros_like(block))
    return out


def sweep_to_features(s: dict[str, torch.Tensor], target: str, outputs: list[str], db_floor: float) -> torch.Tensor:
    """``{"s11": (n, P) complex, ...}`` -> raw ``(n, F)`` features (before standardising)."""
    parts = []
    for name in outputs:
        value = s[name]
        if target == "complex":
            parts += [value.real, value.imag]
        else:
            parts.append((20.0 * torch.log10(value.abs().clamp_min(1e-15))).clamp_min(db_floor))
    return torch.cat(parts, dim=1)


def read_surrogate_file(path: str | Path) -> dict[str, Any]:
    """The checked contents of a surrogate file (format and version)."""
    import tunekit

    path = Path(path)
    if not path.is_file():
        raise SurrogateFileError(f"surrogate file {str(path)!r} does not exist; fit one with "
                                 f"'tunekit surrogate fit DATASET --out {path}'")
    try:
        data = load_tensors(path, "surrogate file", hint="is it a tunekit surrogate?")
    except UnsafeFileError as exc:
        raise SurrogateFileError(str(exc)) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SurrogateFileError(f"surrogate file {str(path)!r} is not a tunekit surrogate (key 'format' is "
                                 f"{data.get('format') if isinstance(data, dict) else type(data).__name__!r}, expected {FORMAT!r})")
    if data.get("format_version") != FORMAT_VERSION:
        raise SurrogateFileError(f"surrogate file {str(path)!r} has format_version {data.get('format_version')!r}; this tunekit "
                                 f"{tunekit.__version__} reads version {FORMAT_VERSION}. Refit it with 'tunekit surrogate fit'")
    missing = [k for k in ("num_screws", "screw_names", "screw_low", "screw_high", "frequencies_mhz", "target", "outputs",
                           "architecture", "state_dict", "feature_mean", "feature_scale", "tunekit_version") if k not in data]
    if missing:
        raise SurrogateFileError(f"surrogate file {str(path)!r} lacks the key(s) {missing}; the file is damaged, refit it")
    return data


class SurrogateFilter(FilterModel):
    """A filter served by a neural surrogate fitted to measured pairs (``tunekit surrogate fit``).

    All units are one unit: the unit the data were measured on. The network runs batched on the
    device like any filter; screw positions outside the fitted range extrapolate, so keep the
    environment's screws within ``screw_low``/``screw_high`` (the data set's range, as it does).

    Keyword parameters: the fields of ``SurrogateParams`` (``tunekit.data.params``).
    """

    Params = SurrogateParams

    def __init__(self, path: str, *, dtype: str = SurrogateParams.model_fields["dtype"].default,
                 device: str | torch.device = "cpu", **params: Any):
        fields = keyword_values(SurrogateParams, {"path": path, "dtype": dtype, **params}, type(self).__name__)
        (num_screws, passband_mhz, return_loss_db, allow_other_version, dtype) = (
            fields[k] for k in ("num_screws", "passband_mhz", "return_loss_db", "allow_other_version", "dtype"))
        import tunekit

        self.path = Path(path)
        data = read_surrogate_file(self.path)
        where = f"surrogate file {str(self.path)!r}"
        if data["tunekit_version"] != tunekit.__version__:
            message = (f"{where} was written by tunekit {data['tunekit_version']}, this is tunekit {tunekit.__version__}")
            if not allow_other_version:
                raise SurrogateFileError(f"{message}; refit it with 'tunekit surrogate fit', or set "
                                         "filter.allow_other_version = true to load it anyway")
            warnings.warn(message, stacklevel=2)
        stored_m = int(data["num_screws"])
        if num_screws is not None and num_screws != stored_m:
            raise SurrogateFileError(f"{where} models {stored_m} screws ({', '.join(data['screw_names'])}) but the recipe's "
                                     f"filter.num_screws is {num_screws}; use a surrogate fitted on {num_screws}-screw data")
        arch = data["architecture"]
        first = data["state_dict"].get("body.0.weight")
        if first is None or first.shape[1] != stored_m or len(data["screw_names"]) != stored_m:
            raise SurrogateFileError(f"{where}: its network takes {None if first is None else first.shape[1]} inputs but key "
                                     f"'num_screws' says {stored_m}; the file is damaged, refit it")
        self.device = torch.device(device)
        self.dtype = torch.float64 if dtype == "float64" else torch.float32
        self.num_screws = stored_m
        self.screw_names = list(data["screw_names"])
        self.screw_unit = data.get("screw_unit", "normalised")
        self.screw_low = data["screw_low"].to(self.device, self.dtype)
        self.screw_high = data["screw_high"].to(self.device, self.dtype)
        self.frequencies_mhz = data["frequencies_mhz"].to(self.device, self.dtype)
        self.target, self.outputs = data["target"], list(data["outputs"])
        self.validation = data.get("validation") or {}
        tuned = data.get("tuned_screws")
        self._tuned = None if tuned is None else torch.as_tensor(tuned, dtype=self.dtype, device=self.device)
        stored_spec = spec_from_dict(data.get("spec"))
        if passband_mhz is not None:
            rl = return_loss_db if return_loss_db is not None else (stored_spec.return_loss_db if stored_spec else 20.0)
            self.spec = Spec(passband_mhz=(float(passband_mhz[0]), float(passband_mhz[1])), return_loss_db=rl)
        elif stored_spec is not None:
            self.spec = stored_spec if return_loss_db is None else Spec(stored_spec.passband_mhz, return_loss_db,
                                                                        stored_spec.insertion_loss_db, stored_spec.rejection)
        else:
            raise SurrogateFileError(f"{where} carries no spec (its data set had none); give filter.passband_mhz = [f1, f2] "
                                     "and filter.return_loss_db in the recipe")
        pca = data.get("pca_basis")
        self.network = SurrogateNetwork(stored_m, int(arch["out_features"]), list(arch["hidden"]), arch["activation"],
                                        None if pca is None else pca.float())
        try:
            self.network.load_state_dict(data["state_dict"])
        except RuntimeError as exc:
            raise SurrogateFileError(f"{where}: the weights do not fit the architecture stored with them ({str(exc)[:300]}); "
                                     "the file is damaged, refit it") from None
        self.network.to(self.device, self.dtype).eval()
        self._mean = data["feature_mean"].to(self.device, self.dtype)
        self._scale = data["feature_scale"].to(self.device, self.dtype)
        self._centre = (self.screw_high + self.screw_low) / 2
        self._half = (self.screw_high - self.screw_low) / 2

    def units(self, seeds: torch.Tensor) -> TensorDict:
        """One unit whatever the seed (the one the data were measured on); batch ``(n,)``."""
        return self.single_unit(seeds)

    def measure(self, screws: torch.Tensor, units: TensorDict | None = None) -> Sweep:
        screws = self.screw_positions(screws, f"surrogate {str(self.path)!r}")
        with torch.no_grad():
            features = self.network((screws - self._centre) / self._half)
        s = features_to_sweep(features, self._mean, self._scale, self.target, self.outputs, self.frequencies_mhz.shape[0])
        return Sweep(self.frequencies_mhz, s["s11"], s.get("s21"))

    def tuned_screws(self, units: TensorDict) -> torch.Tensor | None:
        """The data set's tuned positions (known for sets sampled from a simulator), else None."""
        if self._tuned is None:
            return None
        return self._tuned.expand(units.batch_size[0], -1).clone()
