"""What ``tunekit response`` computes: screw positions from a file, the response of a recipe's filter.

The command itself is ``tunekit.commands.response``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch

from tunekit.errors import TunekitError

def read_screws(text_or_path: str, names: list[str]) -> list[float]:
    """Screw positions from a file: a JSON list, a JSON object ``{name: position}``, or numbers
    separated by commas or white space, one per screw in the model's order."""
    path = Path(text_or_path)
    if not path.is_file():
        raise TunekitError(
            f"--screws {text_or_path!r}: not 'tuned', 'random' or an existing file; a file holds "
            f"{len(names)} positions ({', '.join(names)}) as a JSON list, a JSON object or plain numbers"
        )
    text = path.read_text(encoding="utf-8").strip()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        try:
            data = [float(x) for x in re.split(r"[,\s]+", text) if x]
        except ValueError:
            data = None
    if isinstance(data, int | float):
        data = [data]
    if isinstance(data, dict):
        unknown = sorted(set(data) - set(names))
        missing = [n for n in names if n not in data]
        if unknown or missing:
            raise TunekitError(
                f"{path}: screw names must be exactly {', '.join(names)}"
                + (f"; unknown: {', '.join(unknown)}" if unknown else "")
                + (f"; missing: {', '.join(missing)}" if missing else "")
            )
        data = [data[n] for n in names]
    if not isinstance(data, list) or len(data) != len(names) or not all(isinstance(x, int | float) for x in data):
        raise TunekitError(f"{path}: expected {len(names)} numbers, one per screw ({', '.join(names)})")
    return [float(x) for x in data]


def response_of_recipe(recipe, screws: str = "tuned", unit: int | None = None, device: str = "cpu"):
    """``(model, units, positions (1, m), sweep)`` of the recipe's filter at the chosen screws, in
    float64 (the files written from it carry exact frequencies and conserve power to ~1e-15)."""
    model = recipe.build("filter", device=device, dtype="float64")
    seed = recipe.env.unit_seed if unit is None else unit
    units = model.units(torch.tensor([seed], dtype=torch.int64))
    if screws == "tuned":
        positions = model.tuned_screws(units)
        if positions is None:
            raise TunekitError(
                f"filter {recipe.component('filter').component.name!r} does not know its tuned screw "
                "positions; use --screws random or --screws FILE"
            )
    elif screws == "random":
        generator = torch.Generator().manual_seed(int(recipe.seed))
        u = torch.rand(1, model.num_screws, generator=generator, dtype=torch.float64)
        low, high = model.screw_low.double().cpu(), model.screw_high.double().cpu()
        positions = (low + u * (high - low)).to(model.dtype).to(model.device)
    else:
        values = read_screws(screws, list(model.screw_names))
        positions = torch.tensor([values], dtype=model.dtype, device=model.device)
    return model, units, positions, model.measure(positions, units)
