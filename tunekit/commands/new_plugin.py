"""``tunekit new-plugin NAME``: write a working plugin package to start a filter model from.

The package: ``pyproject.toml`` (entry point in group ``tunekit``), the hook module, one filter model
(a resonator tuned by one screw, to be replaced by the product's physics), its contract test with
``tunekit.testing`` and a recipe extending the built-in DAgger recipe (``tunekit:agents/dagger.toml``). ``pip install -e`` it and
``tunekit run`` the recipe.
"""

from __future__ import annotations

import re
from pathlib import Path

import click

from tunekit.errors import TunekitError

NAME = re.compile(r"[a-z][a-z0-9]*(-[a-z0-9]+)*")

PYPROJECT = '''\
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "{dist}"
version = "0.1.0"
description = "A tunekit filter model: {name}."
readme = "README.md"
requires-python = ">=3.11"
dependencies = ["tunekit>=0.1"]

[project.optional-dependencies]
test = ["pytest>=8"]

# tunekit finds the plugin through this entry point group; the value is the module holding the hooks.
[project.entry-points.tunekit]
{name} = "{module}"

[tool.setuptools.packages.find]
where = ["src"]

[tool.pytest.ini_options]
testpaths = ["tests"]
'''

README = '''\
# {dist}

A tunekit plugin: the filter model `{name}` (`src/{module}/filter.py`).

    pip install --no-build-isolation -e .        # registers the entry point (group "tunekit")
    tunekit list filter                          # shows {name} and its parameters
    python -m pytest -q                          # the tunekit contract test
    tunekit run recipes/{name}.toml              # trains a DAgger student on it

Replace the physics in `filter.py` by your product's; keep the contract the test checks
(see "Writing a plugin" in tunekit's README).
'''

HOOKS = '''\
"""{dist}: the tunekit filter model ``{name}``.

This module holds only the hooks; the model (and torch) is imported inside them, so that
``tunekit --help`` stays fast with the plugin installed.
"""

from tunekit import hookimpl

__version__ = "0.1.0"


@hookimpl
def register_filter_models(register):
    from {module}.filter import {cls}

    register({cls}, "{name}")
'''

FILTER = '''\
"""The ``{name}`` filter model: one resonator on a line, tuned by one screw.

Replace the physics with your product's. The resonator is a series RLC matched at resonance,
``Z = Z0 (1 + j Q x)``, ``x = f / f_r - f_r / f``, so ``S11 = j Q x / (2 + j Q x)``. The screw moves the
resonance, ``f_r = f0 (1 + e + s z)``: ``z`` is the normalised screw position in
[-screw_limit, screw_limit], ``s`` the relative shift per screw unit and ``e`` the unit's
manufacturing error, drawn from its seed. A unit is tuned at ``z* = -e / s``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import torch
from pydantic import Field
from tensordict import TensorDict

from tunekit.errors import TunekitError
from tunekit.filters import FilterModel, Spec, Sweep


def _uniform(seeds: torch.Tensor) -> torch.Tensor:
    """``(n,)`` floats in [0, 1) from a hash of each seed: the same for a seed whatever its batch."""
    x = (seeds * 0x9E3779B1 + 0x27D4EB2F) & 0xFFFFFFFF
    for multiplier in (0x7FEB352D, 0x846CA68B):
        x = ((x ^ (x >> 16)) * multiplier) & 0xFFFFFFFF
    return (x ^ (x >> 15)).to(torch.float64) / 2.0**32


class {cls}(FilterModel):
    """One resonator tuned by one screw (a template: replace with your filter's physics).

    Each constructor parameter is a recipe key; its ``Field`` holds its constraints and the description
    ``tunekit list filter``, ``tunekit schema`` and the recipe errors show.
    """

    def __init__(
        self,
        centre_mhz: Annotated[float, Field(gt=0, description="centre frequency f0 of the passband, MHz")] = 1000.0,
        bandwidth_mhz: Annotated[float, Field(gt=0, description="passband width, MHz")] = 4.0,
        return_loss_db: Annotated[float, Field(gt=0, lt=60, description=(
            "spec: S11 <= -return_loss_db over the passband, dB"))] = 20.0,
        q_loaded: Annotated[float, Field(gt=0, description="loaded quality factor Q of the resonator")] = 20.0,
        sensitivity: Annotated[float, Field(gt=0, lt=0.1, description=(
            "relative shift of the resonance per screw unit (s)"))] = 0.01,
        tolerance: Annotated[float, Field(ge=0, lt=0.1, description=(
            "manufacturing: the resonance of a unit deviates uniformly within +-this fraction (e)"))] = 0.02,
        screw_limit: Annotated[float, Field(gt=0, description=(
            "the screw turns within [-screw_limit, +screw_limit], normalised units"))] = 3.0,
        span_mhz: Annotated[float, Field(gt=0, description=(
            "width of the sweep, centred on f0, MHz: wide enough to see the resonance of any unit at any "
            "screw position, so that the observation tells which way to turn"))] = 80.0,
        num_points: Annotated[int, Field(ge=11, le=10_000, description="points of the sweep")] = 201,
        dtype: Annotated[Literal["float32", "float64"], Field(description=(
            "torch dtype of the returned tensors"))] = "float32",
        device: str | torch.device = "cpu",
    ):
        self.device = torch.device(device)
        self.dtype = torch.float64 if dtype == "float64" else torch.float32
        self.num_screws = 1
        self.screw_names = ["z1"]
        self.screw_low = torch.full((1,), -screw_limit, dtype=self.dtype, device=self.device)
        self.screw_high = torch.full((1,), screw_limit, dtype=self.dtype, device=self.device)
        f1, f2 = centre_mhz - bandwidth_mhz / 2, centre_mhz + bandwidth_mhz / 2
        span = max(span_mhz, bandwidth_mhz)
        if centre_mhz - span / 2 <= 0:
            raise TunekitError(f"filter ({name}): span_mhz {{span}} reaches below 0 MHz around {{centre_mhz}} MHz")
        self._f64 = torch.linspace(centre_mhz - span / 2, centre_mhz + span / 2, num_points,
                                   dtype=torch.float64, device=self.device)
        self.frequencies_mhz = self._f64.to(self.dtype)
        self.spec = Spec(passband_mhz=(f1, f2), return_loss_db=return_loss_db)
        self.centre_mhz, self.q_loaded = centre_mhz, q_loaded
        self.sensitivity, self.tolerance = sensitivity, tolerance

    def units(self, seeds: torch.Tensor) -> TensorDict:
        """Units ``(n,)``: ``seed`` (every model keeps it) and ``error``, the relative resonance error."""
        seeds = torch.as_tensor(seeds, dtype=torch.int64, device=self.device).reshape(-1)
        error = self.tolerance * (2 * _uniform(seeds) - 1)
        return TensorDict({{"seed": seeds, "error": error}}, batch_size=[seeds.shape[0]], device=self.device)

    def measure(self, screws: torch.Tensor, units: TensorDict) -> Sweep:
        """Sweep of each unit at ``(n, 1)`` screw positions; ``(n, P)`` complex S11."""
        z = self.screw_positions(screws, "{name}").to(torch.float64)  # (n, 1)
        f_r = self.centre_mhz * (1 + units["error"][:, None] + self.sensitivity * z)  # (n, 1)
        x = self.q_loaded * (self._f64 / f_r - f_r / self._f64)  # (n, P)
        s11 = 1j * x / (2 + 1j * x)
        complex_dtype = torch.complex128 if self.dtype == torch.float64 else torch.complex64
        return Sweep(self.frequencies_mhz, s11.to(complex_dtype))

    def tuned_screws(self, units: TensorDict) -> torch.Tensor:
        """``(n, 1)`` screw positions where the resonance sits at the centre frequency."""
        return (-units["error"] / self.sensitivity)[:, None].to(self.dtype)
'''

TEST = '''\
"""The ``{name}`` filter model fits tunekit's contract (tunekit.testing) and the plugin registers cleanly."""

import {module}
from {module}.filter import {cls}
from tunekit.testing import check_filter_model, check_plugin


def test_passes_the_filter_model_contract():
    check_filter_model({cls})
    check_filter_model({cls}, {{"dtype": "float64", "q_loaded": 40.0}})


def test_the_plugin_registers_{snake}():
    assert check_plugin({module}, name="{dist}") == {{"filter": ["{name}"]}}
'''

RECIPE = '''\
# tunekit run recipes/{name}.toml
# DAgger (tunekit's built-in recipe agents/dagger.toml, shipped with the package) learns to tune the
# {name} filter from its tuned_screws: the env's z*-aware oracle teaches a student that reads only
# the measured sweep. On the template's one-resonator filter: 100 % of 100 held-out units at 1.02x
# the oracle's steps after about 10 s of training (seed 1). "tunekit:agents/td3.toml" extends the
# same way for an RL agent (on this filter TD3 tuned 46-58 % within 40,000 env steps).
description = "DAgger tunes the {name} plugin's filter"
extends = "tunekit:agents/dagger.toml"
seed = 1

[filter]
kind = "{name}"

[env]
num_envs = 64
max_steps = 30

[agent]
hidden_dims = [128, 128]
beta_decay_env_steps = 10000

[train]
env_steps = 20000
eval_every_episodes = 200
eval_episodes = 100

[eval]
episodes = 100
'''


def write_plugin(name: str, out: Path | str) -> Path:
    """Write the plugin package ``tunekit-NAME`` into ``out`` (a new folder); its path."""
    if not NAME.fullmatch(name):
        raise TunekitError(f"new-plugin {name!r}: the name is the recipe's kind; use lower-case letters, digits and "
                           "single '-' between words, starting with a letter (e.g. 'my-cavity')")
    root = Path(out)
    if root.exists() and any(root.iterdir()):
        raise TunekitError(f"new-plugin: {str(root)!r} exists and is not empty; choose another --out")
    words = name.split("-")
    dist = f"tunekit-{name}"
    module = "tunekit_" + "_".join(words)
    cls = "".join(w.capitalize() for w in words) + ("" if words[-1] == "filter" else "Filter")
    values = {"name": name, "dist": dist, "module": module, "cls": cls, "snake": "_".join(words)}
    files = {
        "pyproject.toml": PYPROJECT,
        "README.md": README,
        f"src/{module}/__init__.py": HOOKS,
        f"src/{module}/filter.py": FILTER,
        f"tests/test_{values['snake']}.py": TEST,
        f"recipes/{name}.toml": RECIPE,
    }
    for relative, template in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(template.format(**values), encoding="utf-8")
    return root


@click.command(name="new-plugin")
@click.argument("name")
@click.option("--out", type=click.Path(file_okay=False), help="folder to write (default ./tunekit-NAME)")
def new_plugin(name, out):
    """Write a working plugin package tunekit-NAME: one filter model NAME, its contract test, a recipe."""
    from tunekit.cli import console

    root = write_plugin(name, out or f"tunekit-{name}")
    console.print(f"wrote {root}/ (filter model {name!r}). Next:\n"
                  f"  pip install --no-build-isolation -e {root}\n"
                  f"  python -m pytest -q {root}/tests\n"
                  f"  tunekit run {root}/recipes/{name}.toml", highlight=False)
