"""What every filter model is: screws in, S-parameter sweeps out, batched over units.

Shapes: ``n`` is the batch (one row per environment / unit), ``m`` the number of screws,
``P`` the number of frequency points.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch

from tunekit.errors import ParameterProblems, TunekitError

if TYPE_CHECKING:
    from tensordict import TensorDict

    from tunekit.filters.bench import BenchEffects



class FilterParameterProblems(ParameterProblems):
    """Parameters of a filter model that do not fit together; holds every problem found.

    Each filter model subclasses it with its ``kind`` (the registry name), which heads the message.
    """

    kind = "filter"
    table = "filter"


def validate_filter_fields(cls: type, given: dict, error: type[FilterParameterProblems]) -> None:
    """The recipe validator's checks of ``cls``'s parameters, for a filter built directly in Python: every
    field problem raised at once as ``error``."""
    import pydantic

    from tunekit.registry import params_model

    try:
        params_model(cls)(**given)
    except pydantic.ValidationError as exc:
        problems = [f"filter.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}, got {e.get('input')!r}" for e in exc.errors()]
        raise error(problems) from None

@dataclass
class Sweep:
    """One VNA sweep per unit.

    Attributes:
        frequencies_mhz: ``(P,)`` sweep frequencies in MHz, ascending.
        s11: ``(n, P)`` complex reflection at port 1.
        s21: ``(n, P)`` complex transmission, or None when the model does not give it.
        s22: ``(n, P)`` complex reflection at port 2, or None.
    """

    frequencies_mhz: torch.Tensor
    s11: torch.Tensor
    s21: torch.Tensor | None = None
    s22: torch.Tensor | None = None

    @property
    def num_units(self) -> int:
        return self.s11.shape[0]

    def s11_db(self) -> torch.Tensor:
        """``(n, P)`` |S11| in dB (negative: -20 dB means 20 dB return loss)."""
        return db(self.s11)

    def s21_db(self) -> torch.Tensor:
        """``(n, P)`` |S21| in dB."""
        if self.s21 is None:
            raise ValueError("this sweep carries no S21")
        return db(self.s21)

    def __getitem__(self, index) -> "Sweep":
        pick = lambda t: None if t is None else t[index]
        return Sweep(self.frequencies_mhz, self.s11[index], pick(self.s21), pick(self.s22))


def db(s: torch.Tensor) -> torch.Tensor:
    """20 log10 |s|, floored at -300 dB so a perfect match stays finite."""
    return 20.0 * torch.log10(s.abs().clamp_min(1e-15))


@dataclass(frozen=True)
class RejectionMask:
    """|S21| must stay at or below ``-rejection_db`` between ``start_mhz`` and ``stop_mhz``."""

    start_mhz: float
    stop_mhz: float
    rejection_db: float


@dataclass(frozen=True)
class Spec:
    """The specification a tuned unit must meet.

    Attributes:
        passband_mhz: ``(f1, f2)`` passband edges in MHz.
        return_loss_db: required return loss over the passband (S11 <= -return_loss_db), dB > 0.
        insertion_loss_db: optional maximum insertion loss in the passband (|S21| >= -x dB).
        rejection: stop-band masks on |S21|.
    """

    passband_mhz: tuple[float, float]
    return_loss_db: float = 20.0
    insertion_loss_db: float | None = None
    rejection: tuple[RejectionMask, ...] = field(default_factory=tuple)

    def __post_init__(self):
        f1, f2 = self.passband_mhz
        if not f2 > f1:
            raise ValueError(f"spec passband_mhz {self.passband_mhz}: the upper edge must exceed the lower")
        if self.return_loss_db <= 0:
            raise ValueError(f"spec return_loss_db {self.return_loss_db}: must be > 0 dB")

    def passband_mask(self, frequencies_mhz: torch.Tensor) -> torch.Tensor:
        """``(P,)`` bool: points inside the passband (edges included)."""
        f1, f2 = self.passband_mhz
        return (frequencies_mhz >= f1) & (frequencies_mhz <= f2)

    def worst_return_loss_db(self, sweep: Sweep) -> torch.Tensor:
        """``(n,)`` the smallest return loss over the passband, dB (bigger is better)."""
        inband = self.passband_mask(sweep.frequencies_mhz)
        return -sweep.s11_db()[:, inband].max(dim=1).values

    def margin_db(self, sweep: Sweep) -> torch.Tensor:
        """``(n,)`` how far each unit is inside its spec, dB; >= 0 passes, < 0 by how much it fails.

        The margin is the worst over all criteria (return loss, insertion loss, rejection masks).
        """
        margin = self.worst_return_loss_db(sweep) - self.return_loss_db
        if self.insertion_loss_db is not None or self.rejection:
            s21_db = sweep.s21_db()
            if self.insertion_loss_db is not None:
                inband = self.passband_mask(sweep.frequencies_mhz)
                worst_il = -s21_db[:, inband].min(dim=1).values
                margin = torch.minimum(margin, self.insertion_loss_db - worst_il)
            f = sweep.frequencies_mhz
            for mask in self.rejection:
                band = (f >= mask.start_mhz) & (f <= mask.stop_mhz)
                if band.any():
                    worst_rej = -s21_db[:, band].max(dim=1).values
                    margin = torch.minimum(margin, worst_rej - mask.rejection_db)
        return margin

    def passes(self, sweep: Sweep) -> torch.Tensor:
        """``(n,)`` bool: the unit meets every criterion of the spec."""
        return self.margin_db(sweep) >= 0


class FilterModel(ABC):
    """A filter product type whose units are tuned by screws.

    A *unit* (one manufactured individual) is identified by an integer seed; ``units(seeds)``
    returns its parameters as a TensorDict with batch size ``(n,)``, so an environment can hold one
    unit per env and swap some of them (domain randomisation) by indexed assignment.

    Subclasses set in ``__init__``: ``num_screws``, ``screw_names``, ``screw_low``/``screw_high``
    (``(m,)`` normalised limits), ``frequencies_mhz`` (``(P,)``), ``spec``, ``device``, ``dtype``;
    optionally ``bench_effects`` (``tunekit.filters.bench.BenchEffects``: what a bench adds to ``measure``,
    applied by the tuning environment, which holds the per-env bench state).
    """

    num_screws: int
    screw_names: list[str]
    screw_low: torch.Tensor
    screw_high: torch.Tensor
    frequencies_mhz: torch.Tensor
    spec: Spec
    device: torch.device
    dtype: torch.dtype
    bench_effects: "BenchEffects | None" = None

    @abstractmethod
    def units(self, seeds: torch.Tensor) -> TensorDict:
        """Parameters of the units with these ``(n,)`` int64 seeds; deterministic per seed."""

    @abstractmethod
    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        """Sweep of each unit at ``(n, m)`` normalised screw positions."""

    def tuned_screws(self, units: TensorDict) -> torch.Tensor | None:
        """``(n, m)`` screw positions at which each unit is best tuned, or None when unknown
        (measured data, a real bench)."""
        return None

    def screw_positions(self, screws: torch.Tensor, model: str) -> torch.Tensor:
        """``screws`` as an ``(n, m)`` tensor of the model's dtype and device.

        Raises:
            TunekitError: another shape, naming ``model`` (e.g. ``"coupling-matrix"``) and the screws.
        """
        screws = torch.as_tensor(screws, dtype=self.dtype, device=self.device)
        if screws.ndim != 2 or screws.shape[1] != self.num_screws:
            raise TunekitError(f"filter ({model}): screw positions must be (n, {self.num_screws}) for screws "
                               f"{', '.join(self.screw_names)}; got {tuple(screws.shape)}")
        return screws

    def single_unit(self, seeds: torch.Tensor) -> TensorDict:
        """``units`` of a model with one unit whatever the seed (measured data): just the seeds, batch ``(n,)``."""
        from tensordict import TensorDict  # imported here: diagnosis imports this module without tensordict (~1.3 s)

        seeds = torch.as_tensor(seeds, dtype=torch.int64, device=self.device).reshape(-1)
        return TensorDict({"seed": seeds}, batch_size=[seeds.shape[0]], device=self.device)
