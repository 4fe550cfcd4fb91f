"""What every reward term is: one batched transition in, one ``(n,)`` reward out."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from tunekit.filters.base import FilterModel, Spec, Sweep


@dataclass
class Transition:
    """One screw move of ``n`` units: what a reward term may judge.

    Attributes:
        before: sweep before the move, ``(n, P)`` curves.
        after: sweep after the move.
        spec: the specification the units are tuned to.
        screws_before: ``(n, m)`` screw positions before the move.
        screws_after: ``(n, m)`` screw positions after it (a screw that would have left its range stayed put).
        limit_hits: ``(n, m)`` bool, the screws whose move was refused at a range limit.
        success: ``(n,)`` bool, the spec holds after the move.
        actions: ``(n, m)`` the (valid, clipped) actions in [-1, 1].
    """

    before: Sweep
    after: Sweep
    spec: Spec
    screws_before: torch.Tensor
    screws_after: torch.Tensor
    limit_hits: torch.Tensor
    success: torch.Tensor
    actions: torch.Tensor
    passband_index: torch.Tensor | None = None
    worst_return_loss_before_db: torch.Tensor | None = None
    worst_return_loss_after_db: torch.Tensor | None = None

    def __post_init__(self):
        # Computed here unless the env hands them over (it already has them from the last step).
        if self.passband_index is None:
            self.passband_index = passband_index(self.spec, self.frequencies_mhz)
        if self.worst_return_loss_before_db is None:
            self.worst_return_loss_before_db = worst_return_loss_db(self.before.s11_db(), self.passband_index)
        if self.worst_return_loss_after_db is None:
            self.worst_return_loss_after_db = worst_return_loss_db(self.after.s11_db(), self.passband_index)

    @classmethod
    def from_sweeps(
        cls,
        before: Sweep,
        after: Sweep,
        spec: Spec,
        screws_before: torch.Tensor | None = None,
        screws_after: torch.Tensor | None = None,
        limit_hits: torch.Tensor | None = None,
        actions: torch.Tensor | None = None,
    ) -> "Transition":
        """A transition from two sweeps alone (screws default to zeros, success from the spec)."""
        n = before.num_units
        zeros = torch.zeros(n, 1, device=before.s11.device)
        sb = zeros if screws_before is None else screws_before
        sa = sb if screws_after is None else screws_after
        hits = torch.zeros_like(sa, dtype=torch.bool) if limit_hits is None else limit_hits
        act = torch.zeros_like(sa) if actions is None else actions
        return cls(before, after, spec, sb, sa, hits, spec.passes(after), act)

    @property
    def frequencies_mhz(self) -> torch.Tensor:
        return self.after.frequencies_mhz

    @property
    def num_units(self) -> int:
        return self.after.num_units


def passband_index(spec: Spec, frequencies_mhz: torch.Tensor) -> torch.Tensor:
    """``(B,)`` int64 indices of the sweep points inside the passband."""
    index = spec.passband_mask(frequencies_mhz).nonzero().squeeze(1)
    if index.numel() == 0:
        raise ValueError(f"no sweep point lies in the passband {spec.passband_mhz} MHz")
    return index


def cached_rows(sweep: Sweep, key: str, compute) -> torch.Tensor:
    """``compute(s11_db_rows) -> (k, ...)`` for every row of ``sweep``, computed once per sweep.

    A reward term judging each sweep twice (as "after" now, as "before" next step) computes it once.
    An env that replaces some rows of a sweep (auto-reset) hands the stale rows on
    (``sweep._row_cache[key] = (value, stale_index)``) and only those are recomputed.
    """
    cache = sweep.__dict__.setdefault("_row_cache", {})
    entry = cache.get(key)
    if entry is None:
        value = compute(sweep.s11_db())
    else:
        value, stale = entry
        if stale is None or stale.numel() == 0:
            return value
        value = value.index_copy(0, stale, compute(sweep.s11_db().index_select(0, stale)))
    cache[key] = (value, None)
    return value


def worst_return_loss_db(s11_db: torch.Tensor, passband_index: torch.Tensor) -> torch.Tensor:
    """``(n,)`` smallest in-band return loss, dB, from ``(n, P)`` S11 dB (index gather: no host sync)."""
    return -s11_db.index_select(1, passband_index).amax(dim=1)


class RewardTerm(ABC):
    """A reward term: ``term(transition) -> (n,)``, composed by the env as a weighted sum.

    Constructor parameters are the recipe table's parameters (``weight`` and ``kind`` belong to the
    recipe layer, not to the term). ``setup`` is optional: terms that resolve windows against the
    sweep do it there, or lazily on the first transition.
    """

    key: str = "reward"  # recipe path (``reward.<name>``), set by the env, used in error messages

    def setup(self, filter_model: FilterModel) -> None:
        """Prepare for ``filter_model``'s sweeps and spec."""

    @abstractmethod
    def __call__(self, transition: Transition) -> torch.Tensor:
        """``(n,)`` reward of each unit's move."""
