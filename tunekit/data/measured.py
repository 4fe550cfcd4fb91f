"""``measured``: a data set served as a filter, interpolating between the measured screw states.

Method: **k-nearest-neighbour inverse-distance weighting** on complex S11 (and S21). Screw
positions are scaled by each screw's range (``(z - low) / (high - low)``, so every screw counts the
same), the ``k`` nearest measured states are found (``torch.cdist`` + ``topk``, batched), and the
sweep is ``sum_i w_i S_i / sum_i w_i`` with ``w_i = 1 / d_i^power``. A state within ``1e-9`` of a
measured one returns that measurement exactly (bit for bit). Interpolating the complex values (not dB) keeps
the result a passive, physically shaped sweep between two measurements that differ in phase.

Beyond the sampled hull the model does not guess silently. The hull is the bounding box of the
measured states plus a distance rule: the nearest measured state must lie within ``max_distance``
(scaled units; default twice the largest nearest-neighbour distance among the measurements, so
every point the measurements cover densely enough passes). With ``beyond_hull = "error"`` (default)
a state outside it raises an error naming it; with ``"clamp"`` the state is projected onto the
bounding box (a distance violation is then only warned about), with one warning per model.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.filters.base import FilterModel, Spec, Sweep
from tunekit.data.dataset import find_duplicate_states, read_dataset
from tunekit.data.params import MeasuredParams
from tunekit.filters.params import keyword_values


class OutsideMeasuredHullError(TunekitError):
    """A screw state the measured data do not cover."""

    exit_code = 1


class MeasuredFilter(FilterModel):
    """A filter served straight from measured pairs, interpolated between measured screw states.

    k-nearest-neighbour inverse-distance weighting on complex S11/S21; exact on measured states;
    refuses states outside the measured hull (see ``tunekit.data.measured``).

    Keyword parameters: the fields of ``MeasuredParams`` (``tunekit.data.params``).
    """

    Params = MeasuredParams

    def __init__(self, path: str, *, dtype: str = MeasuredParams.model_fields["dtype"].default,
                 device: str | torch.device = "cpu", **params: Any):
        fields = keyword_values(MeasuredParams, {"path": path, "dtype": dtype, **params}, type(self).__name__)
        neighbours, power, beyond_hull, max_distance = (fields[k] for k in ("neighbours", "power", "beyond_hull", "max_distance"))
        num_screws, passband_mhz, return_loss_db, dtype = (
            fields[k] for k in ("num_screws", "passband_mhz", "return_loss_db", "dtype"))
        self.path = Path(path)
        data = read_dataset(self.path)
        where = f"data set {str(self.path)!r}"
        if num_screws is not None and num_screws != data.num_screws:
            raise TunekitError(f"{where} has {data.num_screws} screws ({', '.join(data.screw_names)}) but the recipe's "
                               f"filter.num_screws is {num_screws}")
        if data.num_pairs < 1:
            raise TunekitError(f"{where} holds no pairs; sample or import some first")
        duplicate = find_duplicate_states(data.screws)
        if duplicate:
            raise TunekitError(f"{where}: pairs {duplicate[0]} and {duplicate[1]} have the same screw state; a measured "
                               "filter needs one sweep per state (drop or average the repeats)")
        self.device = torch.device(device)
        self.dtype = torch.float64 if dtype == "float64" else torch.float32
        complex_dtype = torch.complex128 if self.dtype == torch.float64 else torch.complex64
        self.num_screws = data.num_screws
        self.screw_names = list(data.screw_names)
        self.screw_unit = data.screw_unit
        as_real = lambda a: torch.as_tensor(a, dtype=self.dtype, device=self.device)  # noqa: E731
        self.frequencies_mhz = as_real(data.frequencies_mhz)
        self._range_low, self._range = as_real(data.screw_low), as_real(data.screw_high - data.screw_low)
        self.states = as_real(data.screws)
        self._scaled = (self.states - self._range_low) / self._range
        # the environment may move the screws over the measured box only
        self.screw_low = self.states.min(dim=0).values
        self.screw_high = self.states.max(dim=0).values
        flat = ~(self.screw_high > self.screw_low)
        if flat.any():
            k = int(flat.nonzero()[0, 0])
            raise TunekitError(f"{where}: screw {self.screw_names[k]!r} never moves in the measurements; a measured filter "
                               "cannot tune it")
        self._s11 = torch.as_tensor(data.s11, device=self.device).to(complex_dtype)
        self._s21 = None if data.s21 is None else torch.as_tensor(data.s21, device=self.device).to(complex_dtype)
        self.neighbours = min(neighbours, data.num_pairs)
        self.power = power
        self.beyond_hull = beyond_hull
        self.max_distance = float(max_distance) if max_distance is not None else 2.0 * self._spacing()
        tuned = data.extra.get("tuned_screws")
        self._tuned = None if tuned is None else as_real(tuned)
        if passband_mhz is not None:
            rl = return_loss_db if return_loss_db is not None else (data.spec.return_loss_db if data.spec else 20.0)
            self.spec = Spec(passband_mhz=(float(passband_mhz[0]), float(passband_mhz[1])), return_loss_db=rl)
        elif data.spec is not None:
            self.spec = data.spec if return_loss_db is None else Spec(data.spec.passband_mhz, return_loss_db,
                                                                      data.spec.insertion_loss_db, data.spec.rejection)
        else:
            raise TunekitError(f"{where} carries no spec; give filter.passband_mhz = [f1, f2] and filter.return_loss_db "
                               "in the recipe")
        self._warned = False

    def _spacing(self, block: int = 2048) -> float:
        """The largest nearest-neighbour distance among the measured states (scaled units)."""
        if self._scaled.shape[0] < 2:
            return 1.0
        largest = 0.0
        for start in range(0, self._scaled.shape[0], block):
            d = torch.cdist(self._scaled[start : start + block], self._scaled, compute_mode="donot_use_mm_for_euclid_dist")
            rows = torch.arange(d.shape[0], device=d.device)
            d[rows, rows + start] = float("inf")
            largest = max(largest, float(d.min(dim=1).values.max()))
        return largest

    def units(self, seeds: torch.Tensor) -> TensorDict:
        """One unit whatever the seed (the measured one); batch ``(n,)``."""
        return self.single_unit(seeds)

    def measure(self, screws: torch.Tensor, units: TensorDict | None = None) -> Sweep:
        screws = self.screw_positions(screws, f"measured {str(self.path)!r}")
        tolerance = 1e-9 * self._range
        outside = (screws < self.screw_low - tolerance) | (screws > self.screw_high + tolerance)
        if bool(outside.any()):
            if self.beyond_hull == "error":
                self._refuse(screws, outside.any(dim=1), "outside the box the measurements span")
            self._warn("outside the measured box; they were clamped onto it")
            screws = torch.minimum(torch.maximum(screws, self.screw_low), self.screw_high)
        # the direct difference form, not the matrix-product one, so a measured state is at distance 0 exactly
        distance = torch.cdist((screws - self._range_low) / self._range, self._scaled,
                               compute_mode="donot_use_mm_for_euclid_dist")
        nearest, index = torch.topk(distance, self.neighbours, dim=1, largest=False)
        too_far = nearest[:, 0] > self.max_distance
        if bool(too_far.any()):
            if self.beyond_hull == "error":
                self._refuse(screws, too_far, f"farther than max_distance = {self.max_distance:.3g} screw ranges from "
                                              "every measurement", nearest[:, 0])
            self._warn(f"farther than {self.max_distance:.3g} screw ranges from every measurement")
        # (d_0 / d_i)^p is 1 / d_i^p up to a per-row factor, without overflow for close states
        weights = (nearest[:, :1] / nearest.clamp_min(1e-300)).pow(self.power)
        onehot = torch.zeros_like(weights)
        onehot[:, 0] = 1.0
        weights = torch.where(nearest[:, :1] <= 1e-9, onehot, weights)  # on a measurement: that measurement
        weights = weights / weights.sum(dim=1, keepdim=True)
        blend = lambda s: torch.einsum("nk,nkp->np", weights.to(s.dtype), s[index])  # noqa: E731
        return Sweep(self.frequencies_mhz, blend(self._s11), None if self._s21 is None else blend(self._s21))

    def tuned_screws(self, units: TensorDict) -> torch.Tensor | None:
        """The data set's tuned positions (known for sets sampled from a simulator), else None."""
        if self._tuned is None:
            return None
        return self._tuned.expand(units.batch_size[0], -1).clone()

    def _refuse(self, screws, rows, why: str, distance=None) -> None:
        first = int(rows.nonzero()[0, 0])
        state = ", ".join(f"{n}={v:.4g}" for n, v in zip(self.screw_names, screws[first].tolist()))
        box = ", ".join(f"{n} [{lo:.4g}, {hi:.4g}]" for n, lo, hi in
                        zip(self.screw_names, self.screw_low.tolist(), self.screw_high.tolist()))
        far = f" (nearest measurement {float(distance[first]):.3g} away)" if distance is not None else ""
        raise OutsideMeasuredHullError(
            f"filter (measured {str(self.path)!r}): {int(rows.sum())} of {screws.shape[0]} screw states are {why}; "
            f"the first is row {first}: {state}{far}. Measured box: {box}. Keep the screws inside it, measure more states, "
            "or set filter.beyond_hull = \"clamp\" (or a larger filter.max_distance)")

    def _warn(self, what: str) -> None:
        if not self._warned:
            self._warned = True
            warnings.warn(f"filter (measured {str(self.path)!r}): screw states {what} (reported once)", stacklevel=3)
