"""Recording (screw positions -> sweep) pairs while a policy trains, for the inverse model.

The paper gathers the inverse model's data during RL training (section 3.4): the states the agent
visits, random starts early and the neighbourhood of the tuned state later, where the inverse
model must be precise. ``PairRecorder`` keeps a uniform sample of every state the training env
held (reservoir sampling over all env steps, so the sample does not depend on the budget) and
writes it to the run folder as ``pairs.h5`` in the data-set format (``tunekit.data.dataset``).

The training loop calls ``record(env)`` after every vector step, ``save()`` with every checkpoint
and ``close()`` at the end (set ``[train] record_pairs``). A state that enters the sample is
measured again at ``env.screws`` (for the complex S11/S21 the observation does not keep); with
reservoir sampling that happens about ``record_pairs * ln(env_steps / record_pairs)`` times over a
run, a small share of the physics. The recorder draws from its own generator, so recording does
not change what the agent sees. A resumed run reloads the sample from ``pairs.h5``.

Size: ``record_pairs * P * 16`` bytes per S-parameter (paper-4, 201 points, S11 and S21: 64 MB for
10,000 pairs).
"""

from __future__ import annotations

from pathlib import Path

import torch

from tunekit.data.dataset import Dataset, read_dataset, write_dataset

PAIRS_FILE = "pairs.h5"


class PairRecorder:
    """A uniform sample of the states a training env visits, saved as ``pairs.h5``.

    Args:
        path: the data-set file (``<run>/pairs.h5``); an existing file is loaded as the sample so far.
        filter_model: the env's filter model.
        max_pairs: size of the sample.
        seed: seed of the recorder's own generator.
        seen: states seen so far (for a resumed run: its env steps), default the loaded pairs.
        extra: provenance stored in the file (recipe name, unit seed).
    """

    def __init__(self, path: str | Path, filter_model, max_pairs: int = 10_000, seed: int = 0,
                 seen: int | None = None, extra: dict | None = None):
        self.path = Path(path)
        self.model = filter_model
        self.max_pairs = int(max_pairs)
        self.generator = torch.Generator(device="cpu").manual_seed(int(seed) + 4242)
        self.extra = dict(extra or {})
        m, p = filter_model.num_screws, int(filter_model.frequencies_mhz.numel())
        self.screws = torch.zeros(self.max_pairs, m, dtype=torch.float64)
        self.s11 = torch.zeros(self.max_pairs, p, dtype=torch.complex128)
        self.s21: torch.Tensor | None = None
        self.count = 0
        self.seen = 0
        if self.path.exists():
            data = read_dataset(self.path)
            k = min(data.num_pairs, self.max_pairs)
            self.screws[:k] = torch.from_numpy(data.screws[:k])
            self.s11[:k] = torch.from_numpy(data.s11[:k])
            if data.s21 is not None:
                self.s21 = torch.zeros(self.max_pairs, p, dtype=torch.complex128)
                self.s21[:k] = torch.from_numpy(data.s21[:k])
            self.count = k
            self.seen = k
        if seen is not None:
            self.seen = max(int(seen), self.count)

    @torch.no_grad()
    def record(self, env) -> None:
        """Offer every env's current state (``env.screws``, ``(n, m)``) to the sample."""
        n = env.num_envs
        t = self.seen + 1 + torch.arange(n, dtype=torch.float64)  # 1-based index of each offered state
        self.seen += n
        free = max(self.max_pairs - self.count, 0)
        fill = torch.arange(n) < free
        # Algorithm R: the i-th state replaces a random slot with probability max_pairs / i.
        u = torch.rand(n, generator=self.generator, dtype=torch.float64)
        accept = fill | (u < self.max_pairs / t)
        if not bool(accept.any()):
            return
        rows = accept.nonzero().squeeze(1)
        slots = torch.randint(0, self.max_pairs, (rows.numel(),), generator=self.generator)
        filled = fill[rows]
        slots[filled] = self.count + torch.arange(int(filled.sum()))
        self.count = min(self.count + int(filled.sum()), self.max_pairs)
        index = rows.to(env.device)
        sweep = self.model.measure(env.screws[index], env.units[index])
        self.screws[slots] = env.screws[index].detach().to("cpu", torch.float64)
        self.s11[slots] = sweep.s11.detach().to("cpu", torch.complex128)
        if sweep.s21 is not None:
            if self.s21 is None:
                self.s21 = torch.zeros_like(self.s11)
            self.s21[slots] = sweep.s21.detach().to("cpu", torch.complex128)

    def dataset(self) -> Dataset:
        m, k = self.model, self.count
        return Dataset(
            frequencies_mhz=m.frequencies_mhz.detach().cpu().double().numpy(),
            screws=self.screws[:k].numpy(), s11=self.s11[:k].numpy(),
            s21=None if self.s21 is None else self.s21[:k].numpy(),
            screw_names=list(m.screw_names), screw_low=m.screw_low.detach().cpu().double().numpy(),
            screw_high=m.screw_high.detach().cpu().double().numpy(), spec=m.spec, source="training",
            extra={"recorded": "uniform sample of the states visited during training", "states_seen": self.seen,
                   **self.extra},
        )

    def save(self) -> Path | None:
        """Write the sample to ``path`` atomically (None while it is empty)."""
        if self.count == 0:
            return None
        return write_dataset(self.path, self.dataset())

    close = save


def recorder_for(built, folder, loop) -> PairRecorder | None:
    """The recorder a training run asks for with ``[train] record_pairs`` (None for 0 or unset)."""
    count = getattr(built.recipe.train, "record_pairs", 0) or 0
    if count <= 0:
        return None
    return PairRecorder(folder.inside(PAIRS_FILE, "recorded pairs"), built.filter_model, max_pairs=count, seed=built.recipe.seed,
                        seen=loop.env_steps or None,
                        extra={"recipe": built.recipe.name, "unit_seed": built.recipe.env.unit_seed,
                               "randomize_units": built.recipe.env.randomize_units})
