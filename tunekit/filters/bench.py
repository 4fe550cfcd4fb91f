"""What a measurement bench adds to a simulated filter: screw backlash and hysteresis, robot
positioning error, drift between measurements, VNA trace noise and port phase loading / cable delay.

Who holds what: a filter model *declares* the effects (``FilterModel.bench_effects``, the ``[filter.bench]``
table of ``coupling-matrix``); the tuning environment *holds* the per-env state (``initial_state``:
each screw's actual position, its error and the direction of its last move, the drift so far, the
measurements made), resets it with the episode, and calls the pure functions here on every move
and measurement. The functions are batched over envs and seeded by counters
(``tunekit.env.seeding.measurement_keys``),
so a bench episode is the same whatever else is in the batch.

The model, per screw (normalised screw units; ``c`` the commanded position the env keeps and the
robot knows):

- backlash ``b`` (a play operator): the screw's actual position ``x`` follows ``c`` only once the
  gap exceeds ``b / 2``, ``x <- clamp(x, c - b/2, c + b/2)``: a reversal loses ``b`` of travel;
- hysteresis ``h``: the screw acts as if it stood ``h`` behind its position, on the side it came
  from: electrical position ``x - h * direction`` (direction of the last move, +-1, 0 before any);
- positioning error ``sigma_p``: each move of a screw ends ``sigma_p * N(0, 1)`` off, redrawn on
  every move of that screw (the robot's encoder holds the commanded position: errors do not add up);
- drift ``sigma_d`` MHz: the whole response shifts in frequency by a random walk, one
  ``sigma_d * N(0, 1)`` step per measurement after the episode's first, ``S_meas(f) = S(f - delta)``
  (a uniform thermal expansion of a metal filter scales every resonance and coupling together);
- port phase loading ``theta`` (degrees) and cable delay ``tau`` (ns), ``w = 2 pi f``:
  ``S11 exp(-j(2 theta1 + 2 tau1 w))``, ``S22 exp(-j(2 theta2 + 2 tau2 w))``,
  ``S21 exp(-j(theta1 + theta2 + (tau1 + tau2) w))``;
- trace noise: every point of every trace is multiplied by ``10^(sigma_dB N / 20) exp(j sigma_deg N pi/180)``
  (independent normals; magnitudes in dB, phases in degrees).

Success is judged on the measured sweep, as on a bench: the env's margin, success, rewards,
observations and so the evaluation all read the sweep after these effects. The oracle's steps
(``TuningEnv.oracle_steps``) are the geometry of commanded moves to ``z*`` and take no sweep.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from tunekit.filters.params import BenchEffects  # noqa: F401  (declared without torch, used here)
from tunekit.filters.screws import hash_normal

if TYPE_CHECKING:
    from tensordict import TensorDict
    from tunekit.filters.base import Sweep

# Sub-streams of one measurement key (``tunekit.env.seeding.measurement_keys``).
_SUB_POSITION, _SUB_DRIFT, _SUB_NOISE = 1, 2, 3


def _normal(keys: torch.Tensor, sub: int, width: int, dtype: torch.dtype) -> torch.Tensor:
    """``(n, width)`` standard normals of one sub-stream of the ``(n,)`` int64 keys."""
    return hash_normal(keys, sub, width).to(dtype)


def initial_state(commanded: torch.Tensor) -> TensorDict:
    """Bench state of envs whose screws were just set to ``(n, m)`` commanded positions.

    Fields: ``actual`` ``(n, m)`` (the play operator's output), ``error`` ``(n, m)``,
    ``direction`` ``(n, m)`` (+-1, 0 before any move), ``drift_mhz`` ``(n,)``, ``measurements`` ``(n,)`` int64.
    """
    n = commanded.shape[0]
    from tensordict import TensorDict  # lazy: diagnosis imports this module, not tensordict
    return TensorDict(
        {
            "actual": commanded.clone(),
            "error": torch.zeros_like(commanded),
            "direction": torch.zeros_like(commanded),
            "drift_mhz": torch.zeros(n, dtype=commanded.dtype, device=commanded.device),
            "measurements": torch.zeros(n, dtype=torch.int64, device=commanded.device),
        },
        batch_size=[n],
        device=commanded.device,
    )


def advance(
    state: TensorDict, before: torch.Tensor, after: torch.Tensor, effects: BenchEffects, keys: torch.Tensor
) -> TensorDict:
    """The state after the robot moved screws from ``before`` to ``after`` (commanded, ``(n, m)``)
    and the VNA measures once more (the drift takes one step). Pure: returns a new TensorDict."""
    b = effects.backlash
    move = after - before
    moving = move != 0
    actual = torch.minimum(torch.maximum(state["actual"], after - 0.5 * b), after + 0.5 * b) if b > 0 else after
    direction = torch.where(moving, torch.sign(move), state["direction"])
    error = state["error"]
    if effects.positioning_error > 0:
        drawn = effects.positioning_error * _normal(keys, _SUB_POSITION, move.shape[1], move.dtype)
        error = torch.where(moving, drawn, error)
    drift = state["drift_mhz"]
    if effects.drift_mhz > 0:
        drift = drift + effects.drift_mhz * _normal(keys, _SUB_DRIFT, 1, drift.dtype)[:, 0]
    from tensordict import TensorDict  # lazy: diagnosis imports this module, not tensordict
    return TensorDict(
        {"actual": actual, "error": error, "direction": direction, "drift_mhz": drift,
         "measurements": state["measurements"] + 1},
        batch_size=state.batch_size,
        device=state.device,
    )


def electrical_positions(state: TensorDict, effects: BenchEffects) -> torch.Tensor:
    """``(n, m)`` where the screws act: actual position plus its error, less the hysteresis."""
    z = state["actual"] + state["error"]
    if effects.hysteresis > 0:
        z = z - effects.hysteresis * state["direction"]
    return z


def shift_frequency(s: torch.Tensor, frequencies_mhz: torch.Tensor, shift_mhz: torch.Tensor) -> torch.Tensor:
    """``(n, P)`` traces moved up in frequency by ``(n,)`` MHz: ``s(f - shift)``, linear between
    points, the end values held beyond the sweep."""
    f = frequencies_mhz.to(shift_mhz.dtype)
    query = f[None, :] - shift_mhz[:, None]
    upper = torch.searchsorted(f, query.contiguous()).clamp(1, f.shape[0] - 1)
    lower = upper - 1
    f_low, f_high = f[lower], f[upper]
    w = ((query - f_low) / (f_high - f_low)).clamp(0.0, 1.0).to(s.real.dtype)
    return torch.gather(s, 1, lower) * (1 - w) + torch.gather(s, 1, upper) * w


def measured_sweep(sweep: "Sweep", state: TensorDict, effects: BenchEffects, keys: torch.Tensor) -> "Sweep":
    """What the VNA shows of ``sweep`` (the filter's own response) in this bench state."""
    from tunekit.filters.base import Sweep

    f = sweep.frequencies_mhz
    traces = {"s11": sweep.s11, "s21": sweep.s21, "s22": sweep.s22}
    if effects.drift_mhz > 0:
        traces = {k: None if v is None else shift_frequency(v, f, state["drift_mhz"]) for k, v in traces.items()}
    theta1, theta2 = (math.radians(t) for t in effects.port_phase_deg)
    tau1, tau2 = effects.cable_delay_ns
    if theta1 or theta2 or tau1 or tau2:
        w_ns = 2.0 * math.pi * f.double() * 1e-3  # rad per ns of delay at each point (f in MHz)
        phases = {"s11": 2 * theta1 + 2 * tau1 * w_ns, "s22": 2 * theta2 + 2 * tau2 * w_ns,
                  "s21": theta1 + theta2 + (tau1 + tau2) * w_ns}
        traces = {
            k: None if v is None else v * torch.polar(torch.ones_like(phases[k]), -phases[k]).to(v.dtype)[None, :]
            for k, v in traces.items()
        }
    if effects.noise_db > 0 or effects.noise_deg > 0:
        points = f.shape[0]
        present = [k for k in ("s11", "s21", "s22") if traces[k] is not None]
        real_dtype = sweep.s11.real.dtype
        z = _normal(keys, _SUB_NOISE, 2 * 3 * points, real_dtype).reshape(-1, 3, 2, points)
        for i, k in enumerate(("s11", "s21", "s22")):
            if k in present:
                gain = torch.pow(10.0, effects.noise_db * z[:, i, 0] / 20.0)
                phase = math.radians(effects.noise_deg) * z[:, i, 1]
                traces[k] = traces[k] * torch.polar(gain, phase)
    return Sweep(f, traces["s11"], traces["s21"], traces["s22"])
