"""Named filter designs for ``[filter] kind = "coupling-matrix"  preset = "..."``.

A preset is a set of ``CouplingMatrixFilter`` parameter values; any parameter given in the recipe
replaces the preset's. ``GENERIC`` holds the values every preset starts from (and what
``preset = "none"`` uses for what the recipe leaves out).

Calibration (``python benchmarks/calibrate_presets.py --threads 1``; float64, 200 seeded units,
1000 random starts uniform over each screw's range, greedy tuner on 100 of them; the physics and
the sources of each target are in ``docs/physics.md``, sections "Screw model" and "Calibration"):

- *margin*: worst spec margin over the units at their tuned positions z* (every unit passes there);
- *basin*: half-width h (screw units) of the cube z* +- h in which 95 % of sampled points pass,
  for the nominal unit; *axis*: how far one screw alone may move and still pass;
- *corners*: worst in-band return loss (dB) with every screw at its low limit / at its high
  limit: the nominal unit, the median and the worst of the 200 units (all <= 3 dB), and the
  2-sigma unit the constructor checks (<= 3 dB);
- *random*: median worst in-band return loss at the random starts (dB), share already passing;
- *oracle steps*: moves of a tuner that knows z*, moves every screw straight at it by at most 0.25
  per step and stops at the first passing state (p10 / median / p90);
- *to z-star*: ``ceil(max_k |z_k - z*_k| / 0.25)``, its moves to reach z* exactly (p10 / median / p90);
- *greedy*: a coordinate tuner that sees only S11 (tries +-0.25 on each screw, keeps the move that
  most reduces the paper's distance to the spec line, halves the step when none helps): share that
  reaches the spec within 200 moves, median moves when it does.

  preset       screws  margin   basin, axis  corners low / high: nominal/median/max  random       oracle    to z-star greedy
  paper-4      4       +5.1 dB  0.20, 0.25   0.9/0.9/3.0 (2.5)  0.3/0.3/1.1 (0.8)    3.0 dB, 0 %  6/9/12    7/11/14   83 %, 22
  easy-2       2       +7.1 dB  0.90, 1.08   2.4/2.4/2.9 (2.8)  1.8/1.8/2.3 (2.2)    6.1 dB, 11 % 0/5/8     4/9/12    100 %, 6
  chebyshev-6  11      +4.3 dB  0.20, 0.32   0.2/0.2/0.3 (0.3)  0.9/0.9/2.8 (2.0)    3.3 dB, 0 %  7/10/12   10/12/14  86 %, 50
  folded-4-2   4       +1.0 dB  0.17, 0.23   0.9/0.9/2.6 (2.2)  0.3/0.3/0.9 (0.7)    5.7 dB, 0.2% 6/9/12    7/11/13   79 %, 20
  folded-6-2   6       +1.9 dB  0.22, 0.35   0.6/0.6/2.1 (1.7)  0.4/0.4/1.1 (0.9)    5.0 dB, 0 %  6/10/12   9/12/15   87 %, 29
  chebyshev-8  8       +5.7 dB  0.21, 0.35   0.6/0.7/2.0 (1.2)  0.3/0.3/0.5 (0.5)    3.8 dB, 0 %  7/10/12   10/12/15  98 %, 40
  cavity-12    23      +5.4 dB  0.19, 0.38   1.0/1.0/1.3 (1.2)  1.7/1.7/2.6 (2.4)    3.6 dB, 0 %  9/10/12   12/13/15  -

  (in brackets: the unit 2 standard deviations of the spread out that the constructor checks;
  cavity-12 over 100 units, its worst of 200 is 1.3 / 2.8 dB)

How the numbers were reached: a screw's full travel (6 units) moves its resonator by about a
bandwidth or more (paper-4: sensitivity 0.35 per unit, 2.8 MHz per half turn), leakage onto the
couplings is at its physical size (0.02), and the tuned positions use the middle of the travel
(std 0.6, at least 2 units from each limit), so pushing every screw to one end leaves the filter
far out of tune (the old paper-4, sensitivity 0.15 with leakage 0.15, kept 9.8 dB there, median
over units). Designs are synthesised at 30 dB against a 20 dB spec (folded presets: 25 dB, which
their rejection masks need; easy-2: 20 dB against 11 dB) so the basin stays about 0.2 screw units,
a bit less than one 0.25 step each way, at the higher sensitivity; the random starts then need
the paper's "about 10" moves (its Fig. 11). cavity-12 was measured on 100 units and 300 starts
(``--units 100 --starts 300 --greedy-starts 2``: the greedy tuner on 23 screws is too slow for a
shared 2-core machine) and is designed at 35 dB for its resonator loss (Qu 10000 over a 0.31 %
bandwidth): at 30 dB and Qu 8000 its basin was only 0.08 (resonator screws 0.15, coupling screws
0.03) or 0.11 (0.10, 0.03); at 35 dB and Qu 10000, 0.10 and 0.02 give 0.19 (0.015: 0.19 too).
Resonator sensitivities: paper-4 0.35, easy-2 0.55,
chebyshev-6 0.15 (coupling screws 0.03), folded-4-2 0.18, folded-6-2 0.10, chebyshev-8 0.10: each
the value whose basin is about 0.2.

Corners over the units (``docs/physics.md``, "The ends of travel are far out of tune"): the
constructor checks the nominal unit and the unit 2 standard deviations of the spread out towards
each corner, and every preset holds 3 dB at both corners for all 200 units. Before, a few units
tuned far towards one end stayed above 3 dB (the worst of 200: easy-2 5.3 dB low, folded-4-2
4.8 dB low, chebyshev-6 4.6 dB high, cavity-12 3.1 dB high, paper-4 with coupling screws 3.3 dB
high). The changes, each the smallest that holds: easy-2 linear screws (nonlinearity 0, which
weakened the retracted end) and a tight manufacturing spread (offset_spread 0.1, sensitivity_spread
0.05; a higher sensitivity, 0.7 to 0.85, widened the far-detuned part of its screw box and
broke its seeded learning tests); folded-4-2
sensitivity 0.16 -> 0.18 and offset_spread 0.4; chebyshev-6 offset_spread 0.4; cavity-12
offset_spread 0.5; paper-4's coupling screws (off by default) coupling_sensitivity 0.04. paper-4
itself is unchanged. With the coupling screws switched (worst of 200 units, low / high corner, dB):
paper-4 with 1.1 / 2.7, easy-2 with 2.1 / 2.9, folded-4-2 with 0.2 / 1.6, chebyshev-6 without
2.1 / 0.6, cavity-12 without 2.7 / 1.6; folded-6-2 and chebyshev-8 with coupling screws would be
near-tuned at their resonator sensitivity and take 0.15 when the option is on (0.2 / 2.5 and
0.1 / 2.2); paper-4 and folded-4-2 with ``port_coupling_screws = true`` take 0.4 and 0.2 (at 0.35
paper-4's 2-sigma unit kept 3.1 dB at the low corner, the worst of 200 3.9 dB): ``OPTION_VALUES``,
the values a preset takes for an option it is built with, unless the recipe gives them. GENERIC's sensitivity is 0.7 (was 0.5) so that ``preset = "none"`` builds
from three resonators up (order 1 and 2 need their own sensitivity; the error names it).
"""

from __future__ import annotations

from typing import Any

GENERIC: dict[str, Any] = {
    "order": None,
    "design_return_loss_db": 30.0,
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
    "sensitivity": 0.7,
    "leakage": 0.02,
    "coupling_sensitivity": 0.05,
    "loading": 0.3,
    "nonlinearity": 0.05,
    "offset_spread": 0.6,
    "sensitivity_spread": 0.1,
    "coupling_error": 0.005,
    "tuned_margin": 2.0,
}

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's channel: 4 cavities, only the 4 resonator screws tuned (its other 3 screws stay
    # at their standard position), passband 731-747 MHz, spec S11 <= -20 dB. Synthesised at 30 dB
    # so a tuned unit has margin: the basin of passing states is about 0.2 screw units wide.
    "paper-4": {
        "order": 4,
        "design_return_loss_db": 30.0,
        "return_loss_db": 20.0,
        "passband_mhz": (731.0, 747.0),
        "span_mhz": 32.0,
        "num_points": 201,
        "q_unloaded": 3000.0,
        "sensitivity": 0.35,
        "offset_spread": 0.6,
        # with coupling screws (off here): at the generic 0.05, units whose iris screws are tuned
        # low keep up to 3.3 dB at the all-in corner (the band widens); 0.04 gives 2.7 dB
        "coupling_sensitivity": 0.04,
    },
    # Two resonators and a loose spec: a smoke test an RL agent learns in seconds.
    "easy-2": {
        "order": 2,
        "design_return_loss_db": 20.0,
        "return_loss_db": 11.0,
        "passband_mhz": (731.0, 747.0),
        "span_mhz": 32.0,
        "num_points": 101,
        "q_unloaded": 3000.0,
        "sensitivity": 0.55,
        "nonlinearity": 0.0,
        "offset_spread": 0.1,
        "sensitivity_spread": 0.05,
    },
    # Six resonators with coupling screws on the five inter-resonator irises (11 screws).
    "chebyshev-6": {
        "order": 6,
        "design_return_loss_db": 30.0,
        "return_loss_db": 20.0,
        "passband_mhz": (1805.0, 1880.0),
        "span_mhz": 150.0,
        "num_points": 201,
        "q_unloaded": 4000.0,
        "coupling_screws": True,
        "sensitivity": 0.15,
        "coupling_sensitivity": 0.03,
        "coupling_error": 0.003,
        "offset_spread": 0.4,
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
        "sensitivity": 0.18,
        "offset_spread": 0.4,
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
        "sensitivity": 0.1,
        "coupling_error": 0.003,
    },
    # Eight resonators, resonator screws only: the scale test.
    "chebyshev-8": {
        "order": 8,
        "design_return_loss_db": 30.0,
        "return_loss_db": 20.0,
        "passband_mhz": (3450.0, 3550.0),
        "span_mhz": 200.0,
        "num_points": 201,
        "q_unloaded": 5000.0,
        "sensitivity": 0.1,
        "coupling_error": 0.002,
    },
    # Twelve Ku-band waveguide cavities with a screw on every resonator and on each of the 11
    # irises (23 screws), after the CST-simulated 12th-order filter of IztvAV/mwlab (Data/Filter12):
    # its 12660-12800 MHz sweep, the 12710-12750 MHz passband its units transmit in.
    "cavity-12": {
        "order": 12,
        "design_return_loss_db": 35.0,
        "return_loss_db": 20.0,
        "passband_mhz": (12710.0, 12750.0),
        "span_mhz": 140.0,
        "num_points": 501,
        "q_unloaded": 10000.0,
        "coupling_screws": True,
        "sensitivity": 0.1,
        "coupling_sensitivity": 0.02,
        "coupling_error": 0.003,
        "offset_spread": 0.5,
    },
}


# Values a preset takes when an option is switched on (in the preset or the recipe) and the recipe
# does not give them: the calibrated screw model of that build of the design, applied in the order
# listed (a later option's value replaces an earlier one's). Coupling screws load the resonators
# next to them against their own screws, so with every screw pushed to one end the resonators move
# less and the corner can sit near-tuned; stronger resonator screws keep it far out of tune. In the
# comments: worst in-band return loss at the low / high corner, the worst of 200 units (dB;
# ``tests/filters/test_coupling_matrix.py`` checks every preset with every option).
OPTION_VALUES: dict[str, dict[str, dict[str, Any]]] = {
    # port screws: 0.35 leaves the 2-sigma unit 3.1 dB at the low corner; 0.4: 2.3 / 0.6
    "paper-4": {"port_coupling_screws": {"sensitivity": 0.4}},
    # port screws: 0.18 leaves the 2-sigma unit 3.2 dB at the low corner; 0.2: 2.7 / 0.4
    "folded-4-2": {"port_coupling_screws": {"sensitivity": 0.2}},
    # port screws: 0.1 leaves 3.3 dB at the low corner; 0.12: 1.7 / 0.4. Coupling screws: 0.1
    # leaves the 2-sigma unit 8.2 dB at the high corner (it needs >= 0.14); 0.15: 0.2 / 2.5, with
    # port screws too 0.2 / 1.6 (recipes/scale/folded-6-2.toml's figures)
    "folded-6-2": {"port_coupling_screws": {"sensitivity": 0.12}, "coupling_screws": {"sensitivity": 0.15}},
    # port screws: 0.1 leaves 3.2 dB at the low corner; 0.12: 1.9 / 0.3. Coupling screws: 0.1
    # leaves the 2-sigma unit 16.5 dB at the high corner (it needs >= 0.14); 0.15: 0.1 / 2.3, with
    # port screws too 0.2 / 1.7 (recipes/scale/chebyshev-8.toml's figures)
    "chebyshev-8": {"port_coupling_screws": {"sensitivity": 0.12}, "coupling_screws": {"sensitivity": 0.15}},
}


def preset_values(name: str | None, given: dict[str, Any] | None = None) -> dict[str, Any]:
    """The full parameter values of a preset (GENERIC for None); KeyError for unknown names.

    With ``given`` (the recipe's own values), an option it or the preset switches on adds that
    option's ``OPTION_VALUES`` for the keys ``given`` leaves unset; ``given`` itself is not merged.
    """
    values = dict(GENERIC)
    if name is None:
        return values
    values.update(PRESETS[name])
    given = given or {}
    for option, extra in OPTION_VALUES.get(name, {}).items():
        if given.get(option, values.get(option)):
            values.update({k: v for k, v in extra.items() if k not in given})
    return values


# -- combline (``[filter] kind = "combline"``, ``tunekit.filters.combline``) ----------------------

# Values every combline design starts from (a preset replaces some; a recipe value replaces both).
COMBLINE_GENERIC: dict[str, Any] = {
    "line_length_deg": 45.0,
    "line_impedance_ohm": 70.0,
    "screw_contact": 8.0,
    "screw_limit": 3.0,
    "screw_fringe": 0.03,
    "loading": 0.3,
    "next_coupling": 0.02,
    "electric_margin": 2.0,
    "gap_spread": 0.03,
    "q_spread": 0.1,
    "tap_spread": 0.005,
    "coupling_spread": 0.003,
    "parasitic_coupling": 0.005,
    "port_delay_ps": 5.0,
    "port_delay_spread_ps": 2.0,
}

# The designs: passband, sweep, spec, order, Qu and screws of the coupling-matrix presets of the
# same name (so a policy trained there sees the same observation and action shapes), with the
# combline's own manufacturing spread. ``length_spread`` (relative std of every rod's electrical
# length) is set per design so the tuned positions spread about 0.4 screw units: a narrower band
# needs tighter rods for the same screws.
COMBLINE_PRESETS: dict[str, dict[str, Any]] = {
    "paper-4": {"base": "paper-4", "length_spread": 0.0025, "port_delay_ps": 10.0, "port_delay_spread_ps": 3.0},
    "chebyshev-6": {"base": "chebyshev-6", "length_spread": 0.002, "port_delay_ps": 5.0, "port_delay_spread_ps": 2.0},
    "cavity-12": {"base": "cavity-12", "length_spread": 0.0001, "port_delay_ps": 1.0, "port_delay_spread_ps": 0.5},
}

# what a combline design takes from the coupling-matrix preset it is based on
COMBLINE_FROM_BASE = ("order", "design_return_loss_db", "return_loss_db", "passband_mhz", "span_mhz", "num_points",
                      "q_unloaded", "sensitivity")


def combline_values(name: str, given: dict[str, Any] | None = None) -> dict[str, Any]:
    """The full parameter values of the combline preset ``name`` (KeyError for unknown names), with
    ``given`` (the recipe's values other than ``preset`` and ``dtype``) replacing them."""
    base = dict(PRESETS[COMBLINE_PRESETS[name]["base"]])
    values: dict[str, Any] = {**COMBLINE_GENERIC, **{k: v for k, v in COMBLINE_PRESETS[name].items() if k != "base"}}
    for key in COMBLINE_FROM_BASE:
        values[key] = base[key]
    values["coupling_screws"] = bool(base.get("coupling_screws", False))
    values["coupling_sensitivity"] = base.get("coupling_sensitivity", 0.05)
    values.update({k: v for k, v in (given or {}).items() if k not in ("preset", "dtype")})
    return values

