"""A running mean/variance normaliser of observation features (optional for every agent)."""

from __future__ import annotations

import torch
from torch import nn


class RunningNormalizer(nn.Module):
    """``(x - mean) / sqrt(var + eps)``, with mean and variance merged batch by batch (Chan et al.).

    The statistics are buffers, so they travel with ``state_dict`` and follow ``.to(device)``.
    ``update`` is called on the observations an agent collects (not on replayed ones), ``forward``
    on everything it feeds its networks.

    Args:
        dim: features.
        eps: added to the variance.
        clip: normalised values are clipped to ``[-clip, clip]``.
    """

    def __init__(self, dim: int, eps: float = 1e-8, clip: float = 10.0):
        super().__init__()
        self.eps, self.clip = eps, clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of a ``(n, dim)`` batch."""
        x = x.detach().to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(dim=0)
        batch_var = x.var(dim=0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var = m2 / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = self.mean.to(x.dtype)
        std = (self.var + self.eps).sqrt().to(x.dtype)
        return ((x - mean) / std).clamp(-self.clip, self.clip)
