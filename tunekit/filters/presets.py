"""Named filter designs for ``[filter] kind = "coupling-matrix"  preset = "..."``.

A preset is a set of ``CouplingMatrixFilter`` parameter values; any parameter given in the recipe
replaces the preset's. ``GENERIC`` holds the values every preset starts from (and what
``preset = "none"`` uses for what the recipe leaves out).

Calibration (``python benchmarks/calibrate_presets.py --threads 1``; float64, 200 seeded units,
1000 random starts uniform over each screw's range, greedy tuner on 100 of them):

- *units pass*: share of units whose tuned positions z* meet the spec, and the worst margin;
- *basin*: half-width h (screw units) of the cube z* +- h in which 95 % of sampled points pass,
  for the nominal unit; *axis*: how far one screw alone may move and still pass;
- *oracle steps*: ``ceil(max_k |z_k - z*_k| / 0.25)``, the moves of a tuner that knows z* and moves
  every screw by at most 0.25 per step (p10 / median / p90 / max);
- *to spec*: the same tuner's moves until the spec first holds (it stops inside the basin);
- *greedy*: a coordinate tuner that sees only S11 (tries +-0.25 on each screw, keeps the move that
  most reduces the paper's distance to the spec line, halves the step when none helps): share that
  reaches the spec within 200 moves, median moves when it does.

  preset       screws  units pass (worst)  basin, axis  start passes  oracle steps  to spec     greedy
  paper-4      4       100 % (+1.6 dB)     0.20, 0.24   0.2 %         7/12/16/20    5/10/14/19  87 %, 21
  easy-2       2       100 % (+5.1 dB)     0.79, 0.83   11 %          4/9/13/17     0/5/9/13    100 %, 7
  chebyshev-6  11      100 % (+1.6 dB)     0.16, 0.24   0 %           11/14/17/20   8/11/14/19  88 %, 52
  folded-4-2   4       100 % (+1.0 dB)     0.21, 0.27   0.2 %         8/11/15/20    5/9/13/18   78 %, 18
  folded-6-2   6       100 % (+1.9 dB)     0.21, 0.30   0 %           9/12/16/20    6/10/14/19  96 %, 27
  chebyshev-8  8       100 % (+2.3 dB)     0.15, 0.22   0 %           10/13/16/20   8/11/14/19  96 %, 42

How the numbers were reached: designs are synthesised at 25 dB (easy-2: 20 dB) against a 20 dB
spec (easy-2: 13 dB); the resonator screw sensitivity (change of M[k,k] per screw unit) was chosen
per preset so the basin is about 0.2 screw units, i.e. a bit less than one 0.25 step each way
(paper-4: 0.15; 0.25 gave a basin of only 0.12, 0.10 made 1 % of random starts pass); tuned-position
spread 0.75 (paper-4: 1.0, easy-2: 0.5) with z* kept 1 unit inside the +-3 range puts the oracle at 10-20 moves;
coupling errors of 0.5 % (0.3 % for chebyshev-6 and folded-6-2, 0.2 % for chebyshev-8) are the
largest of 0.2, 0.3, 0.5 and 1 % that kept every one of 400 tested units passing at z*.
"""

from __future__ import annotations

from typing import Any

GENERIC: dict[str, Any] = {
    "order": None,
    "design_return_loss_db": 25.0,
    "return_loss_db": 20.0,
    "insertion_loss_db": None,
    "rejection_masks": [],
    "centre_mhz": None,
    "bandwidth_mhz": None,
    "passband_mhz": None,
    "span_mhz": None,
    "num_points": 201,
    "q_unloaded": 3000.0,
    "transmission_zeros_mhz": [],
    "matrix": None,
    "coupling_screws": False,
    "num_screws": None,
    "screw_limit": 3.0,
    "screw_limits": None,
    "sensitivity": 0.25,
    "leakage": 0.15,
    "coupling_sensitivity": 0.05,
    "loading": 0.3,
    "nonlinearity": 0.1,
    "offset_spread": 0.75,
    "sensitivity_spread": 0.1,
    "coupling_error": 0.005,
    "tuned_margin": 1.0,
}

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's channel: 4 cavities, only the 4 resonator screws tuned (its other 3 screws stay
    # at their standard position), passband 731-747 MHz, spec S11 <= -20 dB. Synthesised at 25 dB
    # so a tuned unit has margin: the basin of passing states is a few tenths of a screw unit wide.
    "paper-4": {
        "order": 4,
        "design_return_loss_db": 25.0,
        "return_loss_db": 20.0,
        "passband_mhz": (731.0, 747.0),
        "span_mhz": 32.0,
        "num_points": 201,
        "q_unloaded": 3000.0,
        "sensitivity": 0.15,
        "offset_spread": 1.0,
    },
    # Two resonators and a loose spec: a smoke test an RL agent learns in seconds.
    "easy-2": {
        "order": 2,
        "design_return_loss_db": 20.0,
        "return_loss_db": 13.0,
        "passband_mhz": (731.0, 747.0),
        "span_mhz": 32.0,
        "num_points": 101,
        "q_unloaded": 3000.0,
        "sensitivity": 0.4,
        "offset_spread": 0.5,
    },
    # Six resonators with coupling screws on the five inter-resonator irises (11 screws).
    "chebyshev-6": {
        "order": 6,
        "design_return_loss_db": 25.0,
        "return_loss_db": 20.0,
        "passband_mhz": (1805.0, 1880.0),
        "span_mhz": 150.0,
        "num_points": 201,
        "q_unloaded": 4000.0,
        "coupling_screws": True,
        "sensitivity": 0.08,
        "coupling_sensitivity": 0.03,
        "coupling_error": 0.003,
    },
    # Folded quartet, one cross coupling M14 < 0: a transmission zero on each side of the band.
    "folded-4-2": {
        "order": 4,
        "design_return_loss_db": 25.0,
        "return_loss_db": 20.0,
        "passband_mhz": (2110.0, 2170.0),
        "transmission_zeros_mhz": [2085.0, 2195.0],
        "rejection_masks": [(2030.0, 2085.0, 20.0), (2195.0, 2250.0, 20.0)],
        "span_mhz": 240.0,
        "num_points": 201,
        "q_unloaded": 4000.0,
        "sensitivity": 0.12,
    },
    # Six poles, asymmetric zeros at 915 and 975 MHz guarding a 925-960 MHz downlink band.
    "folded-6-2": {
        "order": 6,
        "design_return_loss_db": 25.0,
        "return_loss_db": 20.0,
        "passband_mhz": (925.0, 960.0),
        "transmission_zeros_mhz": [915.0, 975.0],
        "rejection_masks": [(880.0, 915.0, 35.0), (975.0, 1000.0, 40.0)],
        "span_mhz": 150.0,
        "num_points": 201,
        "q_unloaded": 4000.0,
        "sensitivity": 0.08,
        "coupling_error": 0.003,
    },
    # Eight resonators, resonator screws only: the scale test.
    "chebyshev-8": {
        "order": 8,
        "design_return_loss_db": 25.0,
        "return_loss_db": 20.0,
        "passband_mhz": (3450.0, 3550.0),
        "span_mhz": 200.0,
        "num_points": 201,
        "q_unloaded": 5000.0,
        "sensitivity": 0.06,
        "coupling_error": 0.002,
    },
}


def preset_values(name: str | None) -> dict[str, Any]:
    """The full parameter values of a preset (GENERIC for None); KeyError for unknown names."""
    values = dict(GENERIC)
    if name is not None:
        values.update(PRESETS[name])
    return values

