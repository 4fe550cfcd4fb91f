"""``tunekit apply``: tune one unit on a bench with the policy of a trained run.

1. Read the run folder with ``tunekit.runs.load_trained``: ``recipe.toml``, the newest checkpoint
   (``checkpoints/final.pt``, else the one ``LATEST`` names: agent state, observation fit, fingerprint) or, for a classical tuner
   (``learns = False``), no checkpoint at all; ``observation.pt`` when the checkpoint has no fit.
2. Build the bench from the bench file's ``[hardware]`` table. Where the bench leaves them out,
   the sweep grid and the spec are the trained filter's, so the observation sees what it was
   fitted on. The bench becomes a ``BenchFilterModel`` (one unit, the episode starting where the
   unit stands) inside an ordinary ``TuningEnv`` with the run's observation and ``[env]``
   settings, and the agent acts on it greedily, exactly as in evaluation.
3. Each step is shown live (the S11 curve against the spec line, the margin, the moves as the robot
   made them) and journaled; the loop stops when the spec is met with a guard band to spare
   (``margin_db``, default 0.5 dB, for noise, drift and the fixture) or the step budget ends.
   A policy step wider than the bench's ``max_move`` is split into several moves (or refused
   before the first move, ``wide_steps = "refuse"``).
4. A verification sweep, taken after the last move with the VNA's sweep set-up checked again
   (grid, sweep type, IF bandwidth; ``ScpiVna.check_state``), decides the verdict, judged in float64
   on the commanded grid: ``tuned`` (the spec met with the guard band), ``marginal`` (the spec met,
   the guard band not), ``budget`` (the spec not met). The report gives the measured margin.
5. The fixture: a policy that reads the phase of S11 learned it behind the trained filter's port
   phase loading and cable delay; ``apply`` states those and what the bench's fixture is
   (``[hardware] fixture``, measured with ``tunekit bench fixture``), warns beyond
   ``FIXTURE_WARN_DEG`` of S11 phase difference over the passband and refuses beyond
   ``FIXTURE_REFUSE_DEG`` (``accept_fixture`` goes on regardless).
6. The output folder (default ``RUN_DIR/apply/<timestamp>``) receives ``journal/`` (every move and
   sweep, see ``tunekit.hardware.journal``), ``final.s2p`` (the last sweep), ``report.json`` and
   ``report.md``. A fault or Ctrl-C leaves the robot still, the report marked ``fault`` /
   ``interrupted`` and the command to resume (``--resume``: the same output folder, the budget
   less the steps already made; a stateful tuner restarts its search from the current curve).

``--transfer TRANSFER_DIR`` (a ``tunekit transfer`` run folder whose ``[transfer].source`` is
RUN_DIR) puts the paper's transferring phase on the bench: the old policy proposes a move from the
measured curve, the inverse model (``inverse_model.pt``) gives the old-equivalent positions and the
fitted mapping (``mappings.pt``; ``--mapping linear-1000``, default the one fitted on the most
pairs) turns the move into new-unit screw moves (``tunekit.transfer.policy``). The bench's safety
layer still cuts every move to ``max_move``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import AfterValidator, Field

from tunekit.env.build import env_info_of
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError, unknown_name_message
from tunekit.events import publish, trace_payload, watched
from tunekit.filters.export import write_touchstone
from tunekit.hardware.errors import BenchConfigError, HardwareError
from tunekit.hardware.journal import last_positions as journal_positions
from tunekit.hardware.journal import plain_json, read_journal
from tunekit.recipe import load_recipe
from tunekit.records import Record, read_json_record
from tunekit.runfolder import RunFolder
from tunekit.runs.loading import TrainedRun, load_trained
from tunekit.safety import load_tensors, no_links
from tunekit.writing import write_json_atomic, write_text_atomic, writing
from tunekit.settings import EnvSettings
from tunekit.transfer.inverse import InverseModel
from tunekit.transfer.policy import TransferObservation, TransferredPolicy

REPORT = "report.json"
#: guard band above the spec at which apply stops, dB
DEFAULT_MARGIN_DB = 0.5
#: S11 phase difference over the passband between the trained fixture and the bench's (degrees) at
#: which a phase-reading policy is warned about, and refused
FIXTURE_WARN_DEG = 10.0
FIXTURE_REFUSE_DEG = 20.0
#: the statuses apply writes into report.json (``ApplyResult.status``, and ``running`` while it runs)
STATUSES = ("running", "tuned", "marginal", "budget", "fault", "interrupted", "refused", "dry-run")


def _finite_seconds(value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError("must be a finite number of seconds >= 0")
    return value


class ApplyReport(Record):
    """``report.json`` as ``--resume`` reads it back: the keys it continues from are checked, the others kept."""

    steps: Annotated[int, Field(ge=0)]
    status: Literal[STATUSES]
    history: list[dict[str, Any]] = []
    sessions: Annotated[int, Field(ge=0)] = 0
    seconds: Annotated[float, AfterValidator(_finite_seconds)] = 0.0
    dry_run: bool = False


@dataclass
class ApplyResult:
    """What ``apply`` did.

    Attributes:
        folder: the output folder.
        status: ``tuned`` (the verification sweep meets the spec with the guard band), ``marginal``
            (it meets the spec, not the guard band), ``budget`` (it fails the spec when the steps ran
            out), ``fault``, ``interrupted``, ``refused`` (before the first move: a wide step or the
            fixture), ``dry-run``.
        steps: policy steps made (over all resumed sessions).
        margin_db: spec margin of the verification sweep (>= 0 passes), dB.
        report: the report dict also written to ``report.json``.
    """

    folder: Path
    status: str
    steps: int
    margin_db: float
    report: dict[str, Any] = field(default_factory=dict)


def load_bench(bench_path: str | Path, overrides=(), **changes):
    """The ``Bench`` of a bench file (a recipe with a ``[hardware]`` table of kind ``bench``)."""
    recipe = load_recipe(bench_path, list(overrides))
    spec = recipe.component("hardware")
    if spec.component.name != "bench":
        raise BenchConfigError(f"{bench_path}: [hardware] kind = {spec.component.name!r} is one instrument; apply needs "
                               "kind = \"bench\" with [hardware.vna] and [hardware.robot] tables")
    params = spec.params.model_copy(update=changes)
    return spec.component.build(params)


@dataclass
class FittedTransfer:
    """A fitted transfer mapping (and inverse model) from a ``tunekit transfer`` run folder."""

    folder: Path
    label: str
    strategy: Any
    inverse: Any
    settings: Any


def load_transfer(transfer_dir: str | Path, run_dir: str | Path, mapping: str | None = None) -> FittedTransfer:
    """The mapping ``mapping`` (default: the one fitted on the most pairs) of a transfer run."""
    folder = RunFolder.open(transfer_dir)
    recipe = load_recipe(folder.recipe_path, saved=True)
    if "transfer" not in recipe.settings or not recipe.has("transfer"):
        raise TunekitError(f"--transfer {str(transfer_dir)!r}: its recipe has no [transfer] table; is it a tunekit transfer run?")
    settings = recipe.settings["transfer"]
    source, run = Path(settings.source), Path(run_dir)
    if source.exists() and run.exists() and source.resolve() != run.resolve():
        raise TunekitError(f"--transfer {str(transfer_dir)!r} transfers the policy of {settings.source!r}, not of "
                           f"{str(run_dir)!r}; apply that run, or a transfer made from this one")
    spec = recipe.component("transfer")
    strategy = spec.build()
    kind = spec.component.name
    if not strategy.needs_pairs:
        return FittedTransfer(folder.path, kind, strategy, None, settings)
    mappings_path, inverse_path = folder.path / "mappings.pt", folder.path / "inverse_model.pt"
    for path in (mappings_path, inverse_path):
        if not path.exists():
            raise TunekitError(f"--transfer {str(transfer_dir)!r} has no {path.name}; did the transfer run finish?")
    mappings = load_tensors(mappings_path, "transfer mappings")
    if not isinstance(mappings, dict):
        raise TunekitError(f"--transfer {str(transfer_dir)!r}: {mappings_path.name} holds a {type(mappings).__name__}, "
                           "not the mapping table tunekit writes")
    label = mapping or f"{kind}-{max(settings.pairs)}"
    if label not in mappings:
        raise TunekitError(f"--transfer {str(transfer_dir)!r}: " + unknown_name_message("mapping", label, mappings))
    strategy.load_state_dict(mappings[label])
    inverse = InverseModel.from_state_dict(load_tensors(inverse_path, "inverse model"),
                                           where=f"{inverse_path}")
    return FittedTransfer(folder.path, label, strategy, inverse, settings)


@dataclass
class _Session:
    """What one ``apply`` session works with, from the output folder to the bench."""

    run_dir: str | Path
    bench_path: str | Path
    out: Path
    policy: TrainedRun
    transfer: FittedTransfer | None
    previous: ApplyReport | None
    bench: Any
    spec: Any
    display: _Display
    console: Any
    margin_db: float
    budget: int
    report: dict[str, Any]
    started: float = field(default_factory=time.perf_counter)

    @property
    def steps_done(self) -> int:
        return self.previous.steps if self.previous else 0

    @property
    def resume_command(self) -> str:
        return f"tunekit apply {self.run_dir} --bench {self.bench_path} --out {self.out} --resume"

    def seconds(self) -> float:
        return (self.previous.seconds if self.previous else 0.0) + time.perf_counter() - self.started

    def write_progress(self) -> None:
        """``report.json`` as it stands, with the command that resumes it: written before the first move and
        after each step, so an apply killed outright (-9, power) leaves a report that ``--resume`` continues from."""
        _write_report(self.out, {**self.report, "seconds": self.seconds(), "resume": self.resume_command})


def apply(run_dir: str | Path, bench_path: str | Path, *, transfer_dir: str | Path | None = None, mapping: str | None = None,
          out: str | Path | None = None, max_steps: int | None = None, dry_run: bool = False, resume: bool = False,
          overrides=(), console=None, live: bool | None = None, margin_db: float = DEFAULT_MARGIN_DB,
          accept_fixture: bool = False) -> ApplyResult:
    """Tune one unit (module docstring). Raises the bench's ``HardwareError`` after writing the report."""
    session = _open_session(run_dir, bench_path, transfer_dir=transfer_dir, mapping=mapping, out=out,
                            max_steps=max_steps, dry_run=dry_run, resume=resume, overrides=overrides,
                            console=console, live=live, margin_db=margin_db)
    session.write_progress()
    bench, model = session.bench, None
    status, error = "running", None
    positions_trusted = session.previous is None  # a resumed session trusts the robot once it agrees with the journal
    try:
        bench.connect(journal=session.out / "journal")
        _check_resumed_positions(session)
        positions_trusted = True
        model = bench.filter_model(spec=session.spec, dtype=session.policy.built.filter_model.dtype, reset_to="current")
        env, agent = _build_tuner(session, model, accept_fixture)
        _tune(session, env, agent, model)
        status = _verify_and_judge(session, model)
    except HardwareError as exc:
        status, error = "fault", exc
    except BenchConfigError as exc:  # refused before the first move (wide steps, the fixture)
        status, error = "refused", exc
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        _close(session, status, error, model, positions_trusted)
    if error is not None:
        if "resume" in session.report:
            session.console.print(f"[yellow]resume with:[/] {session.report['resume']}", highlight=False)
        raise error
    session.display.finish(session.report)
    report = session.report
    return ApplyResult(session.out, status, int(report["steps"]), float(report.get("margin_db", math.nan)), report)


def _open_session(run_dir, bench_path, *, transfer_dir, mapping, out, max_steps, dry_run, resume, overrides, console,
                  live, margin_db) -> _Session:
    """Read the run, the transfer and the bench, check the budget and open the output folder (nothing moves yet)."""
    from rich.console import Console

    if not (math.isfinite(margin_db) and 0 <= margin_db <= 20):
        raise TunekitError(f"--margin-db {margin_db}: the guard band must be a finite number of dB in [0, 20]")
    console = console or Console(stderr=True)
    policy = load_trained(run_dir)
    transfer = load_transfer(transfer_dir, run_dir, mapping) if transfer_dir is not None else None
    recipe, sim = policy.recipe, policy.built.filter_model
    if out is None:  # inside the run folder: refused where apply/ is a link (the run's own parts: RunFolder.open)
        out = no_links(run_dir, f"apply/{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}", "apply output folder")
    out = Path(out)
    previous = _previous_report(out, resume)
    budget = max_steps or (recipe.eval.max_steps or recipe.env.max_steps)
    steps_done = previous.steps if previous else 0
    if budget - steps_done <= 0:
        raise TunekitError(f"{out}: the step budget ({budget}) is already used up ({steps_done} steps); "
                           "give a larger --steps to go on")
    bench = load_bench(bench_path, overrides, **({"dry_run": True} if dry_run else {}))
    f = sim.frequencies_mhz.detach().cpu().double().numpy()
    if hasattr(bench.vna, "use_grid"):
        bench.vna.use_grid(float(f[0]), float(f[-1]), int(f.shape[0]))
    spec = bench.resolve_spec(sim.spec)
    display = _Display(console, spec, live)
    if bench.dry_run:
        bench.on_move = lambda record: display.dry_run_move(record, bench.screw_names)
    with writing(out, "free some space or choose another --out"):
        out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "run": str(run_dir), "bench": str(bench_path), "agent": recipe.component("agent").component.name,
        "checkpoint": None if policy.checkpoint is None else str(policy.checkpoint),
        "spec": {"passband_mhz": list(spec.passband_mhz), "return_loss_db": spec.return_loss_db,
                 "insertion_loss_db": spec.insertion_loss_db},
        "budget": budget, "guard_band_db": margin_db, "dry_run": bench.dry_run,
        "sessions": (previous.sessions if previous else 0) + 1,
        "history": list(previous.history) if previous else [], "status": "running", "steps": steps_done,
    }
    return _Session(run_dir, bench_path, out, policy, transfer, previous, bench, spec, display, console, margin_db,
                    budget, report)


def _check_resumed_positions(session: _Session) -> None:
    """On ``--resume``, the robot must stand where the journal left it (a gantry that counts its screws takes the
    journal's positions)."""
    previous, bench = session.previous, session.bench
    if previous is None or previous.dry_run or bench.dry_run:
        return
    records = read_journal(session.out / "journal", missing_ok=True)
    sessions = [i for i, r in enumerate(records) if r.get("type") == "session"]
    earlier = records[: sessions[-1]] if sessions else records  # before the session this connect began
    if getattr(bench.robot, "dead_reckoned", False):
        bench.restore_positions(journal_positions(earlier), f"--resume {session.out}")
    else:
        bench.check_positions(journal_positions(earlier), f"--resume {session.out}")


def _build_tuner(session: _Session, model, accept_fixture: bool):
    """The one-unit env on the bench and the run's agent set up on it (the fixture and wide steps checked first)."""
    recipe, built, transfer, bench, report = (session.policy.recipe, session.policy.built, session.transfer,
                                              session.bench, session.report)
    sim, agent, observation = built.filter_model, built.agent, built.observation
    env_settings = {**recipe.env.model_dump(), "num_envs": 1, "max_steps": session.budget - session.steps_done,
                    "randomize_units": False}
    if transfer is not None:
        observation = TransferObservation(observation, transfer.inverse)
        move_scale = transfer.settings.max_move or float(np.max(bench.max_move))
        env_settings["step_size"] = move_scale
        report["transfer"] = {"folder": str(transfer.folder), "mapping": transfer.label, "move_scale": move_scale}
    notes = report.setdefault("notes", [])
    fixture = fixture_check(observation, sim, bench, session.spec, accept=accept_fixture)
    report["fixture"] = fixture
    split = wide_step_check(bench, float(env_settings["step_size"]))
    for note in (fixture.get("note"), split):
        if note:
            session.console.print(f"[yellow]note:[/] {note}", highlight=False)
            notes.append(note)
    env = bench_env(TuningEnv)(model, observation, {}, EnvSettings(**env_settings), seed=recipe.seed, auto_reset=False,
                               success_margin_db=session.margin_db)
    spec_for_agent = dataclasses.replace(env_info_of(env), filter_model=sim)  # the design, not the bench
    if transfer is not None:  # the old agent sees the old observation and moves at the old step
        spec_for_agent = dataclasses.replace(spec_for_agent, observation_dim=int(observation.source_dim),
                                             step_size=float(recipe.env.step_size))
    agent.setup(spec_for_agent, recipe.seed)
    if session.policy.agent_state is not None:
        _check_fingerprint(session.policy, spec_for_agent)
        agent.load_state_dict(session.policy.agent_state)
    if transfer is not None:
        agent = TransferredPolicy(agent, transfer.strategy, observation, step_size=float(recipe.env.step_size),
                                  old_low=sim.screw_low.float(), old_high=sim.screw_high.float(),
                                  move_scale=env_settings["step_size"])
    agent.reset(torch.zeros(1, dtype=torch.int64))
    return env, agent


def _tune(session: _Session, env, agent, model) -> None:
    """Greedy policy steps until the guard band is reached or the budget ends, each journaled, reported and shown."""
    bench, spec, report, display = session.bench, session.spec, session.report, session.display
    obs = env.get_observations()
    margin = float(spec.margin_db(bench.as_sweep(model.last_sweep))[0])  # float64, commanded grid
    report["start_positions"] = bench.last_positions().tolist()
    display.start(bench, model, margin, session.steps_done, session.budget)
    if watched():
        publish("apply.start", plain_json({
            "run": str(session.run_dir), "bench": str(session.bench_path), "out": str(session.out),
            "agent": report["agent"], "spec": report["spec"], "budget": session.budget,
            "guard_band_db": session.margin_db, "steps": session.steps_done,
            "screw_names": list(bench.screw_names), "screw_low": bench.screw_low, "screw_high": bench.screw_high,
            "history": report["history"], "dry_run": bench.dry_run}))
        _publish_sweep(model, spec, step=session.steps_done, margin_db=margin,
                       worst_return_loss_db=float(spec.worst_return_loss_db(bench.as_sweep(model.last_sweep))[0]),
                       positions=bench.last_positions())
    with display:
        for step in range(session.steps_done + 1, session.budget + 1):
            if margin >= session.margin_db:
                break
            actions = agent.act(obs, explore=False)
            before, env_before = bench.last_positions(), env.screws[0].detach().cpu().double().numpy()
            obs, _, _, extras = env.step(actions)
            requested = env.screws[0].detach().cpu().double().numpy() - env_before  # after the env's limit rule
            judged = bench.as_sweep(model.last_sweep)  # float64, commanded grid
            margin, worst = float(spec.margin_db(judged)[0]), float(spec.worst_return_loss_db(judged)[0])
            moves = model.last_moves
            made = bench.last_positions() - before
            limited = np.any([m["limited"] for m in moves], axis=0) if moves else np.zeros(bench.num_screws, bool)
            row = {"step": step, "margin_db": margin, "worst_return_loss_db": worst,
                   "action": actions[0].tolist(), "requested": requested.tolist(),
                   "applied": made.tolist(), "moves": len(moves), "limited": limited.tolist(),
                   "positions": bench.last_positions().tolist(), "limit_hits": extras["limit_hits"][0].tolist()}
            report["history"].append(row)
            report["steps"] = step
            if bench.journal is not None:
                bench.journal.record("note", text="apply step", **row)
            session.write_progress()
            display.step(model, row)
            if watched():
                _publish_sweep(model, spec, **row)


def _verify_and_judge(session: _Session, model) -> str:
    """The verification sweep after the last move, and the status it gives."""
    bench, spec = session.bench, session.spec
    verification = verify(bench, model, spec, session.margin_db)
    session.report["verification"] = verification
    if watched():
        _publish_sweep(model, spec, step=session.report["steps"], verification=True,
                       margin_db=verification["margin_db"], worst_return_loss_db=verification["worst_return_loss_db"],
                       positions=bench.last_positions())
    margin = verification["margin_db"]
    if bench.dry_run:
        return "dry-run"
    return "tuned" if margin >= session.margin_db else "marginal" if margin >= 0 else "budget"


def _close(session: _Session, status: str, error: BaseException | None, model, positions_trusted: bool) -> None:
    """The final report and ``final.s2p``, whatever happened; the bench is closed even when writing fails.

    A full disk here is a ``WriteError`` (exit 1); the report of the last step stays whole, so ``--resume``
    goes on from it."""
    bench, spec, report, out = session.bench, session.spec, session.report, session.out
    try:
        report["status"] = status
        report["seconds"] = session.seconds()
        report["final_positions"] = bench.last_positions().tolist() if bench.connected and positions_trusted else None
        if error is not None:
            report["error"] = {"type": type(error).__name__, "message": str(error)}
        if status in ("fault", "interrupted", "running"):
            report["resume"] = session.resume_command
        last = getattr(model, "last_sweep", None)
        if last is not None:
            with writing(out / "final", "free some space, then continue with --resume"):
                sweep = bench.as_sweep(last)
                written = write_touchstone(sweep, out / "final", positions=bench.last_positions(),
                                           screw_names=bench.screw_names,
                                           comment=f"tunekit apply: {status} after {report['steps']} steps")
            report["final_touchstone"] = written.name
            report["margin_db"] = float(spec.margin_db(sweep)[0])
            report["worst_return_loss_db"] = float(spec.worst_return_loss_db(sweep)[0])
            report["passed"] = bool(report["margin_db"] >= 0) and status in ("tuned", "marginal")
        _write_report(out, report)
    finally:
        bench.close()
        if watched():
            publish("apply.end", plain_json({key: report.get(key) for key in (
                "status", "steps", "seconds", "margin_db", "worst_return_loss_db", "passed", "error", "resume")}
                | {"out": str(out)}))


def _publish_sweep(model, spec, **fields) -> None:
    """``apply.sweep`` for watchers: the last sweep (dB) with the step's figures."""
    sweep = model.last_sweep
    publish("apply.sweep", plain_json({**fields, "trace": trace_payload(sweep.frequencies_mhz, sweep.s11, sweep.s21,
                                                                        spec.passband_mhz)}))


def verify(bench, model, spec, margin_db: float) -> dict[str, Any]:
    """The verification sweep that decides the verdict: the VNA's set-up checked again, one fresh
    sweep, the spec judged in float64 on the commanded grid. Its ``model.last_sweep`` becomes the
    final sweep."""
    if hasattr(bench.vna, "check_state"):
        bench.vna.check_state(during="the verification sweep")
    sweep = bench.measure()
    model.last_sweep = sweep
    judged = bench.as_sweep(sweep)
    s11_db = 20 * torch.log10(judged.s11[0].abs().clamp_min(1e-15))
    inband = spec.passband_mask(judged.frequencies_mhz)
    worst_index = int(torch.nonzero(inband).squeeze(1)[torch.argmax(s11_db[inband])])
    margin = float(spec.margin_db(judged)[0])
    result = {"margin_db": margin, "worst_return_loss_db": float(spec.worst_return_loss_db(judged)[0]),
              "worst_frequency_mhz": float(judged.frequencies_mhz[worst_index]), "guard_band_db": margin_db,
              "points_in_band": int(inband.sum()), "passed": margin >= 0}
    if hasattr(bench.vna, "state"):
        result["vna_state"] = dict(bench.vna.state)
    if bench.journal is not None:
        bench.journal.record("note", text="verification sweep", **result)
    return result


def wide_step_check(bench, step_size: float) -> str | None:
    """A note when the policy's full step is wider than the bench's ``max_move`` (split into moves),
    or a refusal before the first move (``wide_steps = "refuse"``)."""
    over = step_size > bench.max_move + bench.move_tolerance
    if not np.any(over):
        return None
    listed = ", ".join(f"{n} {mm:g}" for n, mm, o in zip(bench.screw_names, bench.max_move, over) if o)
    pieces = int(np.ceil(np.max(step_size / bench.max_move) - 1e-9))
    if bench.wide_steps == "refuse":
        raise BenchConfigError(
            f"the policy moves a screw up to {step_size:g} per step (env.step_size) and the bench allows at most "
            f"max_move {listed}; with wide_steps = 'refuse' apply stops before the first move. Raise max_move to "
            f"{step_size:g}, or set wide_steps = \"split\" to make each step as {pieces} moves")
    return (f"the policy's step ({step_size:g}) is wider than max_move ({listed}): each step is made as up to {pieces} "
            "moves of at most max_move, then one sweep")


def _fixture_terms(effects) -> tuple[float, float]:
    """``(port-1 phase loading deg, port-1 delay ns)`` of a BenchEffects (or a fixture dict), 0 for none."""
    if effects is None:
        return 0.0, 0.0
    if isinstance(effects, dict):
        return float(effects.get("port_phase_deg", 0.0)), float(effects.get("cable_delay_ns", 0.0))
    return float(effects.port_phase_deg[0]), float(effects.cable_delay_ns[0])


def s11_phase_deg(port_phase_deg: float, cable_delay_ns: float, frequencies_mhz) -> np.ndarray:
    """The S11 phase a fixture adds (a port phase loading and a one-way delay, reflected twice), degrees."""
    f = np.asarray(frequencies_mhz, dtype=np.float64)
    return 2 * port_phase_deg + 2 * cable_delay_ns * 360.0 * f * 1e-3


def fixture_check(observation, trained_model, bench, spec, accept: bool = False) -> dict[str, Any]:
    """What phase/delay the policy trained with and what the bench's fixture is; refuses by the numbers.

    A policy that reads only |S11| does not see the fixture. A phase-reading one sees the S11 phase
    turned by ``2 theta + 2 tau omega``; the difference between the bench's fixture and the trained
    one, over the passband, is the phase it has not learned: up to ``FIXTURE_WARN_DEG`` it goes on,
    up to ``FIXTURE_REFUSE_DEG`` it warns, beyond that it refuses (``accept``: warns only).

    Raises:
        BenchConfigError: the difference exceeds ``FIXTURE_REFUSE_DEG`` and ``accept`` is false.
    """
    reads_phase = bool(getattr(observation, "reads_phase", False))
    trained_phase, trained_delay = _fixture_terms(getattr(trained_model, "bench_effects", None))
    fixture = getattr(bench, "fixture", None)
    result: dict[str, Any] = {"reads_phase": reads_phase,
                              "trained": {"port_phase_deg": trained_phase, "cable_delay_ns": trained_delay},
                              "bench": None if fixture is None else dict(fixture)}
    if not reads_phase:
        result["verdict"] = "not read"
        return result
    if fixture is None:
        result["verdict"] = "unknown"
        result["note"] = (
            f"this policy reads the phase of S11 and trained behind a fixture of {trained_phase:g} deg port phase and "
            f"{trained_delay * 1e3:g} ps delay at port 1; the bench's fixture is unknown. Measure it (tunekit bench fixture "
            "--bench BENCH.toml --standard open, with an open at the filter's port 1) and put the result in the bench "
            "file's [hardware.fixture], or set the VNA's port extension so the reference plane sits where the policy "
            "learned it: the quick-start policy loses nothing up to 10 degrees of S11 phase (about 20 ps at 750 MHz), "
            "needs more steps at 20 and fails most units at 40 (benchmarks/bench_fixture_tolerance.py)")
        return result
    f1, f2 = spec.passband_mhz
    band = np.linspace(f1, f2, 64)
    phase, delay = _fixture_terms(fixture)
    difference = s11_phase_deg(phase, delay, band) - s11_phase_deg(trained_phase, trained_delay, band)
    difference = (difference + 180.0) % 360.0 - 180.0
    worst = float(np.max(np.abs(difference)))
    result["s11_phase_difference_deg"] = worst
    numbers = (f"the policy trained with {trained_phase:g} deg / {trained_delay * 1e3:g} ps at port 1, the bench measures "
               f"{phase:g} deg / {delay * 1e3:g} ps ({fixture.get('source', 'bench file')}): {worst:.1f} degrees of S11 "
               f"phase over the passband")
    if worst <= FIXTURE_WARN_DEG:
        result["verdict"] = "matches"
        return result
    if worst <= FIXTURE_REFUSE_DEG or accept:
        result["verdict"] = "warned"
        result["note"] = (f"{numbers}, beyond the {FIXTURE_WARN_DEG:g} degrees this policy was checked to tolerate; set the "
                          "VNA's port extension to the trained reference plane" + (" (--accept-fixture)" if accept else ""))
        return result
    raise BenchConfigError(
        f"{numbers}, more than {FIXTURE_REFUSE_DEG:g} degrees: the policy would see a phase it never learned on "
        "(benchmarks/bench_fixture_tolerance.py). Set the VNA's port extension (or the fixture's de-embedding) so the "
        "difference is within that, measure the fixture again with tunekit bench fixture, or pass --accept-fixture "
        "to tune anyway")


def bench_env(base):
    """``base`` (``TuningEnv``) whose episodes start where the bench's unit stands, not at a random start.

    The env then works in the robot's own frame: its limit rule (a screw whose move would leave
    the range stays put) sees the real positions, and the bench's safety layer agrees with it.
    """

    class BenchEnv(base):
        def _draw_starts(self, env_ids, episodes):
            here = torch.as_tensor(self.filter.bench.last_positions(), dtype=self.dtype, device=self.device)
            return here.expand(env_ids.shape[0], -1).clone()

    return BenchEnv


def _check_fingerprint(policy: TrainedRun, spec) -> None:
    saved = policy.fingerprint or {}
    now = {"num_screws": spec.num_screws, "observation_dim": spec.observation_dim, "num_points": spec.num_points}
    for key, label in (("num_screws", "screws"), ("observation_dim", "observation features"), ("num_points", "sweep points")):
        if key in saved and saved[key] != now[key]:
            raise BenchConfigError(f"checkpoint {policy.checkpoint}: the policy was trained with {saved[key]} {label}, "
                                   f"the bench gives {now[key]}; check the bench's axes and sweep set-up")


def _previous_report(out: Path, resume: bool) -> ApplyReport | None:
    """The ``report.json`` a ``--resume`` continues from (typed), or None; refuses a folder it would overwrite."""
    path = out / REPORT
    if resume:
        if not path.exists():
            raise TunekitError(f"--resume: {out} has no {REPORT} to resume from")
        previous = read_json_record(path, ApplyReport, "--resume: apply report",
                                    hint="It cannot be resumed: repair the named keys or start again with another --out")
        if previous.status == "tuned":
            raise TunekitError(f"{out}: this unit was already tuned ({previous.steps} steps); nothing to resume")
        return previous
    if (out / "journal").exists():
        raise TunekitError(f"output folder {out} already holds a journal; continue it with --resume or pick another --out")
    return None


def _number(value: Any, spec: str) -> str:
    """``value`` formatted with ``spec``, or ``n/a`` where it is no number (a value JSON wrote as null)."""
    return format(value, spec) if isinstance(value, int | float) and not isinstance(value, bool) else "n/a"


def _write_report(out: Path, report: dict[str, Any]) -> None:
    """``report.json`` and ``report.md``, each written atomically (a full disk: ``WriteError``, the old file whole)."""
    write_json_atomic(out / REPORT, plain_json(report))
    lines = [f"# tunekit apply: {report['status']}", "",
             f"- run: `{report['run']}` (agent {report['agent']}, checkpoint `{report['checkpoint']}`)",
             f"- bench: `{report['bench']}`{' (dry run: no move was sent)' if report['dry_run'] else ''}",
             f"- spec: S11 <= -{report['spec']['return_loss_db']:g} dB over {report['spec']['passband_mhz'][0]:g}-"
             f"{report['spec']['passband_mhz'][1]:g} MHz",
             f"- steps: {report['steps']} of {report['budget']}, in {report['seconds']:.1f} s over {report['sessions']} session(s)"]
    if "margin_db" in report:
        verified = "verification sweep" if "verification" in report else "last sweep"
        lines.append(f"- final margin ({verified}): {_number(report['margin_db'], '+.2f')} dB against a guard band of "
                     f"{report.get('guard_band_db', 0.0):g} dB (worst in-band return loss "
                     f"{_number(report['worst_return_loss_db'], '.2f')} dB); final sweep `{report.get('final_touchstone')}`")
    if report.get("final_positions") is not None:
        lines.append("- final screw positions: " + ", ".join(_number(p, "+.3f") for p in report["final_positions"]))
    for note in report.get("notes", []):
        lines += ["", f"Note: {note}"]
    if "error" in report:
        lines += ["", f"**{report['error']['type']}**: {report['error']['message']}"]
    if "resume" in report:
        lines += ["", f"Resume with `{report['resume']}`."]
    lines += ["", "| step | margin dB | moves made |", "|---:|---:|---|"]
    for row in report["history"]:
        moves = row.get("applied") or row.get("action") or []
        moves = " ".join(_number(m, "+.3f") for m in moves) if isinstance(moves, list) else "n/a"
        lines.append(f"| {row.get('step', '?')} | {_number(row.get('margin_db'), '+.2f')} | {moves} |")
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")


# -- display --------------------------------------------------------------------------------------


def s11_chart(frequencies_mhz: np.ndarray, s11_db: np.ndarray, spec, width: int = 64, height: int = 12) -> str:
    """A text plot of S11 (dB) with the passband edges (``|``) and the spec line (``-``)."""
    f = np.asarray(frequencies_mhz, dtype=np.float64)
    y = np.asarray(s11_db, dtype=np.float64)
    columns = np.interp(np.linspace(f[0], f[-1], width), f, y)
    floor = min(-spec.return_loss_db - 10.0, float(np.floor(columns.min() / 5.0) * 5.0))
    top = 0.0
    rows = [[" "] * width for _ in range(height)]

    def row_of(value: float) -> int:
        return int(round((top - min(max(value, floor), top)) / (top - floor) * (height - 1)))

    grid_f = np.linspace(f[0], f[-1], width)
    inband = (grid_f >= spec.passband_mhz[0]) & (grid_f <= spec.passband_mhz[1])
    spec_row = row_of(-spec.return_loss_db)
    for j in range(width):
        if inband[j]:
            rows[spec_row][j] = "-"
        if j > 0 and inband[j] != inband[j - 1]:
            for r in range(height):
                if rows[r][j] == " ":
                    rows[r][j] = "|"
    for j, value in enumerate(columns):
        rows[row_of(value)][j] = "*" if not inband[j] or value <= -spec.return_loss_db else "o"
    labels = [f"{top - i * (top - floor) / (height - 1):6.1f} " for i in range(height)]
    body = "\n".join(label + "".join(r) for label, r in zip(labels, rows))
    axis = f"{'':7}{f[0]:<10.1f}{'MHz':^{width - 20}}{f[-1]:>10.1f}"
    return body + "\n" + axis


class _Display:
    """Live S11 and margin on a terminal (rich), one plain line per step elsewhere."""

    def __init__(self, console, spec, live: bool | None):
        self.console, self.spec = console, spec
        self.live_enabled = console.is_terminal if live is None else live
        self._live = None
        self.budget = 0

    def __enter__(self):
        if self.live_enabled:
            from rich.live import Live

            self._live = Live(self._render(), console=self.console, refresh_per_second=8, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc):
        if self._live is not None:
            self._live.update(self._render())
            self._live.__exit__(*exc)
            self._live = None

    def start(self, bench, model, margin: float, steps_done: int, budget: int) -> None:
        self.model, self.budget, self.step_no, self.margin = model, budget, steps_done, margin
        self.moves = None
        names = ", ".join(f"{n} {p:+.3f}" for n, p in zip(bench.screw_names, bench.last_positions()))
        self.console.print(f"bench: {bench.vna.describe().get('identity') or 'VNA'}; screws {names}", highlight=False)
        if not self.live_enabled:
            self.console.print(f"step {steps_done}: margin {margin:+.2f} dB", highlight=False)

    def step(self, model, row: dict[str, Any]) -> None:
        self.step_no, self.margin, self.moves = row["step"], row["margin_db"], row.get("applied") or row["action"]
        if self._live is not None:
            self._live.update(self._render())
        else:
            moves = " ".join(f"{m:+.3f}" for m in self.moves)
            self.console.print(f"step {row['step']}/{self.budget}: margin {row['margin_db']:+.2f} dB, moves {moves}",
                               highlight=False)

    def dry_run_move(self, record: dict, names: list[str]) -> None:
        moves = ", ".join(f"{n} {a:+.3f}" for n, a in zip(names, record["applied"]))
        self.console.print(f"[cyan]dry run[/]: would move {moves}  ({record.get('command') or 'no command'})", highlight=False)

    def _render(self):
        from rich.panel import Panel

        sweep = getattr(getattr(self, "model", None), "last_sweep", None)
        if sweep is None:
            return Panel("waiting for the first sweep")
        s11_db = 20 * np.log10(np.maximum(np.abs(sweep.s11), 1e-15))
        chart = s11_chart(sweep.frequencies_mhz, s11_db, self.spec)
        state = "[green]meets the spec[/]" if self.margin >= 0 else "[red]outside the spec[/]"
        moves = "" if self.moves is None else "  moves " + " ".join(f"{m:+.3f}" for m in self.moves)
        title = f"step {self.step_no}/{self.budget}  margin {self.margin:+.2f} dB  {state}{moves}"
        return Panel(chart, title=title, subtitle=f"S11 dB, spec -{self.spec.return_loss_db:g} dB in band")

    def finish(self, report: dict[str, Any]) -> None:
        self.console.print(f"{report['status']}: {report['steps']} steps, margin {report.get('margin_db', float('nan')):+.2f} dB",
                           highlight=False)
