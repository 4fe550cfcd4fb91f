"""``tunekit new-plugin NAME [--kind filter|agent|reward|observation]``: write a working plugin package.

The package: ``pyproject.toml`` (entry point in group ``tunekit``), the hook module, one component of
the kind asked for, its contract test with ``tunekit.testing`` and a recipe that uses it. ``pip
install -e`` it and ``tunekit run`` the recipe (from the folder the command prints, the package root).

- ``filter``: a resonator tuned by one screw (to be replaced by the product's physics); the recipe
  extends the built-in DAgger recipe (``tunekit:agents/dagger.toml``).
- ``agent``: a screw-by-screw probe tuner (a technician's first pass), batched over envs.
- ``reward``: a term paying the move's gain in mean in-band return loss.
- ``observation``: the in-band |S11| dB curve plus its worst point and its slope.

The agent, reward and observation templates declare their parameters in a ``params.py`` that imports
no torch and register the class by path, so ``tunekit list`` stays fast with the plugin installed.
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
description = "A tunekit {label}: {name}."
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

A tunekit plugin: the {label} `{name}` (`src/{module}/{file}.py`). From this folder:

    pip install --no-build-isolation -e .   # registers the entry point (group "tunekit")
    tunekit list {kind} {name}   # shows {name} and its parameters
    python -m pytest -q   # the tunekit contract test
    tunekit run recipes/{name}.toml   # {what_run}

{replace}; keep the contract the test checks (see "Writing a plugin" in tunekit's README).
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


LAZY_HOOKS = """\
\"\"\"{dist}: the tunekit {label} ``{name}``.

The class is registered by its ``"module:Class"`` path with its parameter model (``params.py``, no
torch): ``tunekit list`` and ``tunekit validate --no-build`` read the model, and the class's module
(and torch) is imported only when a recipe builds it.
\"\"\"

from tunekit import hookimpl

__version__ = "0.1.0"


@hookimpl
def {hook}(register):
    from {module}.params import {cls}Params

    register("{module}.{file}:{cls}", "{name}", params={cls}Params)
"""

AGENT_PARAMS = """\
\"\"\"The recipe parameters of ``{name}`` (``[agent] kind = "{name}"``), importable without torch.\"\"\"

from typing import Annotated

from pydantic import Field

from tunekit.registry import ComponentParams


class {cls}Params(ComponentParams):
    \"\"\"Probe sizes of the screw-by-screw tuner.\"\"\"

    move: Annotated[float, Field(gt=0, le=0.5, description=(
        "first probe of every screw, action units (1 = one env step_size)"))] = 0.5
    shrink: Annotated[float, Field(gt=0, lt=1, description=(
        "probe size factor after a round over all screws without a gain"))] = 0.5
    min_move: Annotated[float, Field(gt=0, description="the probe never gets smaller than this, action units")] = 0.05
"""

AGENT = """\
\"\"\"The ``{name}`` agent: a technician's first pass, one screw at a time (a template).

Each env probes one screw by ``move``: a probe that raised the worst in-band margin is kept and
repeated, one that did not is undone and the screw is tried the other way, then the next screw.
After a whole round of screws without a gain the probe shrinks. It reads only what a bench
measures (``observations["margin_db"]``), and its per-env state lives in tensors, so one call
steps every env of the batch. Replace the search with yours; keep the contract the test checks.
\"\"\"

from __future__ import annotations

from typing import Any

import torch

from tunekit.agents import Agent, EnvInfo
from tunekit.registry import validate_params

from {module}.params import {cls}Params


class {cls}(Agent):
    \"\"\"Probes one screw at a time and keeps a move that raised the worst in-band margin (a template).\"\"\"

    Params = {cls}Params
    learns = False  # a tuner: no training phase, `tunekit run` only tests it

    def __init__(self, *, device: str = "cpu", **params: Any):
        p = validate_params({cls}Params, params, "agent")
        self.move, self.shrink, self.min_move = p.move, p.shrink, p.min_move
        self.device = torch.device(device)

    def setup(self, env_info: EnvInfo, seed: int) -> None:
        super().setup(env_info, seed)
        self.device = torch.device(env_info.device)
        self._allocate(env_info.num_envs)

    def _allocate(self, n: int) -> None:
        m = self.env_info.num_screws
        self._best = torch.full((n,), -torch.inf, device=self.device)  # -inf: the episode just started
        self._screw = torch.zeros(n, dtype=torch.int64, device=self.device)
        self._sign = torch.ones(n, device=self.device)
        self._size = torch.full((n,), self.move, device=self.device)
        self._gained = torch.zeros(n, dtype=torch.bool, device=self.device)  # a gain in this round
        self._last = torch.zeros(n, m, device=self.device)

    def reset(self, env_ids: torch.Tensor) -> None:
        env_ids = env_ids.to(self.device)
        self._best[env_ids] = -torch.inf
        self._screw[env_ids], self._sign[env_ids], self._size[env_ids] = 0, 1.0, self.move
        self._gained[env_ids], self._last[env_ids] = False, 0.0

    def act(self, observations, explore: bool = False) -> torch.Tensor:
        margin = observations["margin_db"].to(self.device, torch.float32)
        n, m = margin.shape[0], self.env_info.num_screws
        if n != self._best.numel():  # evaluation may batch otherwise than training
            self._allocate(n)
        fresh = torch.isinf(self._best)
        gain = ~fresh & (margin > self._best)
        miss = ~fresh & ~gain
        self._best = torch.where(fresh | gain, margin, self._best)
        self._gained |= gain
        # a miss: undo the probe, try the other way; after both ways, the next screw
        other_way, next_screw = miss & (self._sign > 0), miss & (self._sign < 0)
        self._sign = torch.where(other_way, -self._sign, torch.where(next_screw, 1.0, self._sign))
        self._screw = torch.where(next_screw, (self._screw + 1) % m, self._screw)
        round_over = next_screw & (self._screw == 0)
        self._size = torch.where(round_over & ~self._gained, (self._size * self.shrink).clamp(min=self.min_move),
                                 self._size)
        self._gained &= ~round_over
        undo = torch.where(miss[:, None], -self._last, torch.zeros_like(self._last))
        probe = torch.zeros(n, m, device=self.device)
        probe[torch.arange(n, device=self.device), self._screw] = self._sign * self._size
        self._last = probe
        return (undo + probe).clamp(-1.0, 1.0)  # |undo| + |probe| <= 2 * move <= 1: never clipped
"""

REWARD_PARAMS = """\
\"\"\"The recipe parameters of ``{name}`` (``[reward.NAME] kind = "{name}"``), importable without torch.\"\"\"

from typing import Annotated

from pydantic import Field

from tunekit.registry import ComponentParams


class {cls}Params(ComponentParams):
    \"\"\"Scale of the mean in-band return-loss gain.\"\"\"

    per_db: Annotated[float, Field(gt=0, description="reward per dB of mean in-band return loss gained")] = 0.1
"""

REWARD = """\
\"\"\"The ``{name}`` reward term: the move's gain in mean in-band return loss (a template).

Where the worst point (the spec's judge) ignores the rest of the band, the mean rewards a move
that improves the whole passband. Positive when the move lowered the mean in-band |S11| in dB.
Replace it with how your experts judge a move; keep the contract the test checks.
\"\"\"

from __future__ import annotations

from typing import Any

import torch

from tunekit.registry import validate_params
from tunekit.rewards import RewardTerm, Transition

from {module}.params import {cls}Params


class {cls}(RewardTerm):
    \"\"\"``per_db`` per dB that the move lowered the mean in-band |S11| (dB).\"\"\"

    Params = {cls}Params

    def __init__(self, **params: Any):
        self.per_db = validate_params({cls}Params, params, self.key).per_db

    def __call__(self, transition: Transition) -> torch.Tensor:
        index = transition.passband_index
        before = transition.before.s11_db()[:, index].mean(dim=1)
        after = transition.after.s11_db()[:, index].mean(dim=1)
        return (self.per_db * (before - after)).to(transition.screws_after.dtype)
"""

OBSERVATION_PARAMS = """\
\"\"\"The recipe parameters of ``{name}`` (``[observation] kind = "{name}"``), importable without torch.\"\"\"

from typing import Annotated

from pydantic import Field

from tunekit.registry import ComponentParams


class {cls}Params(ComponentParams):
    \"\"\"How the in-band curve is scaled.\"\"\"

    db_scale: Annotated[float, Field(gt=0, description=(
        "factor on every dB feature (0.05: -20 dB becomes -1, a scale networks learn well at)"))] = 0.05
"""

OBSERVATION = """\
\"\"\"The ``{name}`` observation: the in-band |S11| curve in dB, its worst point and its slope (a template).

Features, in this order: ``db_scale * S11 dB`` at the passband's points, the worst of them, and
the slope of a straight line through them (dB per point, times ``db_scale``): the tilt a
technician reads off the VNA. Only the measured sweep enters, never screw positions. Replace them
with what your policy should see; keep the contract the test checks.
\"\"\"

from __future__ import annotations

from typing import Any

import torch

from tunekit.filters import Sweep
from tunekit.observations import Observation
from tunekit.registry import validate_params

from {module}.params import {cls}Params


class {cls}(Observation):
    \"\"\"In-band |S11| in dB, plus its worst point and its slope.\"\"\"

    Params = {cls}Params

    def __init__(self, **params: Any):
        self.db_scale = validate_params({cls}Params, params, self.key).db_scale

    def setup(self, filter_model, units, generator) -> None:
        self.index = filter_model.spec.passband_mask(filter_model.frequencies_mhz).nonzero().squeeze(1)
        if self.index.numel() < 2:
            raise ValueError(f"{{self.key}}: the sweep has {{self.index.numel()}} points in the passband; it needs 2 or more")
        x = torch.arange(self.index.numel(), dtype=torch.float64, device=self.index.device)
        self._centred = (x - x.mean()) / ((x - x.mean()) ** 2).sum()  # least-squares slope weights
        self.dim = self.index.numel() + 2

    def __call__(self, sweep: Sweep, screw_moves: torch.Tensor) -> torch.Tensor:
        curve = sweep.s11_db()[:, self.index] * self.db_scale  # (n, B)
        slope = curve.to(torch.float64) @ self._centred.to(curve.device)
        return torch.cat([curve, curve.amax(dim=1, keepdim=True), slope[:, None].to(curve.dtype)], dim=1)
"""

TEST_OTHER = """\
\"\"\"The ``{name}`` {label} fits tunekit's contract (tunekit.testing) and the plugin registers cleanly.\"\"\"

import {module}
from {module}.{file} import {cls}
from tunekit.testing import {check}, check_plugin


def test_passes_the_{kind}_contract():
    {check}({cls})


def test_the_plugin_registers_{snake}():
    assert check_plugin({module}, name="{dist}") == {{"{kind}": ["{name}"]}}
"""

_COMMON_TABLES = """\
[filter]
kind = "coupling-matrix"
preset = "paper-4"
"""

AGENT_RECIPE = """\
# tunekit run recipes/{name}.toml
# The {name} tuner on the paper's 4-screw filter: no training (it does not learn), 100 seeded
# test episodes on held-out units, each move one measurement, against the env's z*-aware oracle.
# The template as written: 92 of 100 units tuned within 200 moves, 63 moves on the tuned ones,
# 6.9x the oracle's (seed 1).
description = "the {name} tuner on paper-4, 100 seeded test episodes"
seed = 1

""" + _COMMON_TABLES + """
[observation]
kind = "s11-db"

[reward.goal]
kind = "goal"

[env]
num_envs = 100
max_steps = 200

[agent]
kind = "{name}"

[eval]
episodes = 100
"""

REWARD_RECIPE = """\
# tunekit run recipes/{name}.toml
# TD3 (tunekit's built-in recipe agents/td3.toml) learns paper-4 with the {name} term added to the
# paper's reward terms; compare its success and steps with `tunekit run tunekit:agents/td3.toml`.
description = "TD3 on paper-4 with the {name} reward term"
extends = "tunekit:agents/td3.toml"

[reward.{snake}]
kind = "{name}"
weight = 1.0
"""

OBSERVATION_RECIPE = """\
# tunekit run recipes/{name}.toml
# DAgger (tunekit's built-in recipe agents/dagger.toml) learns paper-4 reading the {name}
# observation; compare with the built-in recipe's own observation.
description = "DAgger on paper-4 reading the {name} observation"
extends = "tunekit:agents/dagger.toml"

[observation]
kind = "{name}"
"""

KINDS = {
    # kind: (label, class suffix, module file, hook, check, what `tunekit run` does, template, params, test, recipe)
    "filter": ("filter model", "Filter", "filter", "register_filter_models", "check_filter_model",
               "trains a DAgger student on it", None, None, None, None),
    "agent": ("agent", "Tuner", "agent", "register_agents", "check_agent",
              "tests it on 100 held-out paper-4 units", "AGENT", "AGENT_PARAMS", "TEST_OTHER", "AGENT_RECIPE"),
    "reward": ("reward term", "Term", "reward", "register_reward_terms", "check_reward_term",
               "trains TD3 with it", "REWARD", "REWARD_PARAMS", "TEST_OTHER", "REWARD_RECIPE"),
    "observation": ("observation", "Observation", "observation", "register_observations", "check_observation",
                    "trains a DAgger student reading it", "OBSERVATION", "OBSERVATION_PARAMS", "TEST_OTHER",
                    "OBSERVATION_RECIPE"),
}
REPLACE = {"filter": "Replace the physics in `filter.py` by your product's",
           "agent": "Replace the search in `agent.py` by yours",
           "reward": "Replace the judgement in `reward.py` by your experts'",
           "observation": "Replace the features in `observation.py` by what your policy should see"}


def write_plugin(name: str, out: Path | str, kind: str = "filter") -> Path:
    """Write the plugin package ``tunekit-NAME`` with one component of ``kind`` into ``out`` (a new folder); its path."""
    if kind not in KINDS:
        raise TunekitError(f"new-plugin --kind {kind!r}: choose one of {', '.join(KINDS)}")
    if not NAME.fullmatch(name):
        raise TunekitError(f"new-plugin {name!r}: the name is the recipe's kind; use lower-case letters, digits and "
                           "single '-' between words, starting with a letter (e.g. 'my-cavity')")
    root = Path(out)
    if root.exists() and any(root.iterdir()):
        raise TunekitError(f"new-plugin: {str(root)!r} exists and is not empty; choose another --out")
    label, suffix, file, hook, check, what_run, template, params, test, recipe = KINDS[kind]
    words = name.split("-")
    dist = f"tunekit-{name}"
    module = "tunekit_" + "_".join(words)
    cls = "".join(w.capitalize() for w in words)
    cls += "" if cls.endswith(suffix) else suffix
    values = {"name": name, "dist": dist, "module": module, "cls": cls, "snake": "_".join(words), "kind": kind,
              "label": label, "file": file, "hook": hook, "check": check, "what_run": what_run, "replace": REPLACE[kind]}
    files = {"pyproject.toml": PYPROJECT, "README.md": README}
    if kind == "filter":
        files |= {f"src/{module}/__init__.py": HOOKS, f"src/{module}/filter.py": FILTER,
                  f"tests/test_{values['snake']}.py": TEST, f"recipes/{name}.toml": RECIPE}
    else:
        templates = globals()
        files |= {f"src/{module}/__init__.py": LAZY_HOOKS, f"src/{module}/params.py": templates[params],
                  f"src/{module}/{file}.py": templates[template], f"tests/test_{values['snake']}.py": templates[test],
                  f"recipes/{name}.toml": templates[recipe]}
    for relative, text in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text.format(**values), encoding="utf-8")
    return root


@click.command(name="new-plugin")
@click.argument("name")
@click.option("--kind", type=click.Choice(list(KINDS)), default="filter", show_default=True,
              help="the component the package starts with")
@click.option("--out", type=click.Path(file_okay=False), help="folder to write (default ./tunekit-NAME)")
def new_plugin(name, kind, out):
    """Write a working plugin package tunekit-NAME: one component NAME of --kind, its contract test, a recipe."""
    from tunekit.commands.shared import console

    root = write_plugin(name, out or f"tunekit-{name}", kind)
    console.print(f"wrote {root}/ ({KINDS[kind][0]} {name!r}). Next, from {root}/ (the package root):\n"
                  f"  cd {root}\n"
                  "  pip install --no-build-isolation -e .\n"
                  "  python -m pytest -q\n"
                  f"  tunekit run recipes/{name}.toml", highlight=False)
