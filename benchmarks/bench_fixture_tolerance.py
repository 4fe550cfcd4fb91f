"""How much fixture mismatch a phase-reading policy tolerates: success against a residual S11 phase.

    python benchmarks/bench_fixture_tolerance.py RUN_DIR [--episodes 100]

A policy that reads the phase of S11 (``s11-db`` with ``complex_s11``, ``s11-time``) learned it
behind the trained filter's reference plane. A bench whose fixture differs turns S11 by
``2 dtheta + 2 dtau omega``. Rows: the run's own protocol (held-out units, seeded starts) with a
residual port phase loading (the S11 phase turned by 2 dtheta, flat across the band) or a residual
one-way delay (20 ps turn S11 by about 11 degrees at 750 MHz), on both ports; success, mean steps
with failures counted at the step limit, and the S11 phase the residual adds at the band centre.
``tunekit apply`` warns and refuses at ``FIXTURE_WARN_DEG`` / ``FIXTURE_REFUSE_DEG`` of that phase
(``tunekit/procedures/apply.py``); this benchmark is where those numbers come from.
"""

from __future__ import annotations

import argparse

import torch

from tunekit.env import TuningEnv
from tunekit.env.evaluation import evaluate
from tunekit.procedures.apply import FIXTURE_REFUSE_DEG, FIXTURE_WARN_DEG, s11_phase_deg
from tunekit.runs import load_trained

# S11 phase residuals (degrees, flat) and one-way delays (ps)
PHASES_DEG = (0.0, 2.0, 3.0, 5.0, 10.0, 20.0, 40.0)
DELAYS_PS = (5.0, 10.0, 20.0, 40.0, 60.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    trained = load_trained(args.run_dir)
    built = trained.built
    if not getattr(built.observation, "reads_phase", False):
        raise SystemExit(f"{args.run_dir}: its observation reads |S11| only; the fixture cannot matter to it")
    spec = built.recipe.component("filter")
    params = {name: getattr(spec.params, name) for name in type(spec.params).model_fields}
    trained_effects = params.get("bench") or {}
    base_phase = tuple(trained_effects.get("port_phase_deg", (0.0, 0.0)))
    base_delay = tuple(trained_effects.get("cable_delay_ns", (0.0, 0.0)))
    settings = built.recipe.eval if args.episodes is None else built.recipe.eval.model_copy(update={"episodes": args.episodes})
    centre = sum(built.env.filter.spec.passband_mhz) / 2
    rows = [(f"S11 phase {p:+g} deg", (p / 2, 0.0)) for p in PHASES_DEG]
    rows += [(f"delay {d:+g} ps", (0.0, d * 1e-3)) for d in DELAYS_PS]
    print(f"warn at {FIXTURE_WARN_DEG:g} deg, refuse at {FIXTURE_REFUSE_DEG:g} deg of S11 phase over the passband\n")
    print(f"{'residual':<20} {'S11 deg @fc':>11} {'success':>8} {'steps_all':>9}")
    for label, (theta, tau) in rows:
        bench = {**trained_effects,
                 "port_phase_deg": (base_phase[0] + theta, base_phase[1] + theta),
                 "cable_delay_ns": (base_delay[0] + tau, base_delay[1] + tau)}
        model = type(built.env.filter)(**{**params, "bench": bench})
        env = TuningEnv(model, built.env.observation, built.env.rewards, built.env.settings, seed=built.recipe.seed)
        torch.manual_seed(built.recipe.seed)
        result = evaluate(env, built.agent, settings)
        phase = float(s11_phase_deg(theta, tau, [centre])[0])
        print(f"{label:<20} {phase:11.1f} {result.success_rate:8.0%} {result.steps_all_mean:9.1f}", flush=True)


if __name__ == "__main__":
    main()
