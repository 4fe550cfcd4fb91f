"""Hostile input, counted: every case a careless or hostile user might try, and what tunekit did.

    python benchmarks/hostile_input.py            # the table (about 2-4 min on a busy 2-core CPU)
    python benchmarks/hostile_input.py --list     # the cases, one a line
    python benchmarks/hostile_input.py --area csv # one area

Each case writes its files into a fresh temporary folder, runs one ``tunekit`` command in this
process (``tunekit.cli.main``, the console-script entry point) or one Python-API call, and is
classified:

- **clean exit 2**: exit code 2 with a one-paragraph message and no traceback;
- **traceback**: an exception escaped the command (or its output holds ``Traceback``);
- **nonsense accepted**: exit 0 for input that is invalid;
- **other exit**: exit 1 (a failure during a run) where invalid input should have been refused;

and, separately, **data lost** (input points dropped silently, files written outside the chosen
folder, a refused start that leaves folders behind), **code executed** (a pickled payload in a
run folder ran) and **secrets written** (a storage password reached the output or any file).
The targets are zero tracebacks, zero nonsense accepted, zero code executed and zero secrets
written.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pathlib
import sys
import tempfile
import time
import traceback
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SECRET = "hunter2-s3cret"

TINY = """name = "tiny"
seed = 3
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "pca"
n_components = 4
num_samples = 40
[reward.goal]
kind = "goal"
[reward.direction]
kind = "direction"
weight = 10.0
[agent]
kind = "td3"
hidden = [8]
buffer_size = 200
batch_size = 8
learning_starts = 8
[env]
num_envs = 2
max_steps = 5
[train]
env_steps = 20
eval_every_episodes = 2
eval_episodes = 1
checkpoint_every_episodes = 2
[eval]
episodes = 2
num_envs = 2
"""

TUNE = TINY.replace('name = "tiny"', 'name = "tiny-study"') + """
[tune]
trials = 1
[[tune.objectives]]
metric = "eval.success_rate"
[tune.space."agent.lr_actor"]
low = 1e-4
high = 1e-3
log = true
"""


@dataclass
class Outcome:
    rc: int | None
    output: str
    error: str | None = None  # the traceback of an exception that escaped


@dataclass
class Case:
    area: str
    name: str
    run: Callable[[pathlib.Path], Outcome]
    valid: bool = False  # a valid input (exit 0 expected), kept to show the checks do not refuse everything
    lost: Callable[[pathlib.Path, Outcome], bool] | None = None  # data lost / left behind?
    marker: bool = False  # a code-execution payload: did tmp/code-ran appear?
    notes: list[str] = field(default_factory=list)


# -- running -----------------------------------------------------------------------------------


def cli(*argv: str) -> Callable[[pathlib.Path], Outcome]:
    """A case that runs ``tunekit ARGV`` in the case's folder."""

    def run(tmp: pathlib.Path) -> Outcome:
        from tunekit.cli import main

        out, err = io.StringIO(), io.StringIO()
        here = os.getcwd()
        os.chdir(tmp)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                rc = main([a.replace("{tmp}", str(tmp)) for a in argv])
        except BaseException:  # noqa: BLE001  (anything escaping main is a traceback for the user)
            return Outcome(None, out.getvalue() + err.getvalue(), traceback.format_exc())
        finally:
            os.chdir(here)
        return Outcome(rc, out.getvalue() + err.getvalue())

    return run


def api(call: Callable[[pathlib.Path], object]) -> Callable[[pathlib.Path], Outcome]:
    """A case that calls the Python API: a ``TunekitError`` counts as its exit code, anything else as a traceback."""

    def run(tmp: pathlib.Path) -> Outcome:
        from tunekit.errors import TunekitError

        try:
            call(tmp)
        except TunekitError as exc:
            return Outcome(exc.exit_code, str(exc))
        except BaseException:  # noqa: BLE001
            return Outcome(None, "", traceback.format_exc())
        return Outcome(0, "")

    return run


def with_files(files: dict[str, str | bytes], then: Callable[[pathlib.Path], Outcome]) -> Callable[[pathlib.Path], Outcome]:
    def run(tmp: pathlib.Path) -> Outcome:
        for name, content in files.items():
            path = tmp / name
            path.parent.mkdir(parents=True, exist_ok=True)
            (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
        return then(tmp)

    return run


def prepared(setup: Callable[[pathlib.Path], None], then: Callable[[pathlib.Path], Outcome]) -> Callable[[pathlib.Path], Outcome]:
    def run(tmp: pathlib.Path) -> Outcome:
        setup(tmp)
        return then(tmp)

    return run


# -- cases -------------------------------------------------------------------------------------


def recipe_cases() -> list[Case]:
    deep = "a = " + "[" * 5000 + "]" * 5000 + "\n"
    files = {
        "binary": b"\x00\x01\x02\xff\xfe binary \x89PNG",
        "latin-1": 'name = "caf\xe9"\n'.encode("latin-1"),
        "NUL byte": 'name = "a"\x00\n',
        "deep arrays (5000)": deep,
        "deep tables (64)": "a = " + "{b = " * 64 + "1" + "}" * 64 + "\n",
        "empty file": "",
        "comments only": "# nothing\n",
        "TOML syntax error": "seed = 1\n[filter\n",
        "markup kind [/bold]": '[filter]\nkind = "[/bold]"\n',
        "markup kind [link]": '[filter]\nkind = "[link=https://e.vil]coupling-matrix"\n',
        "unknown table": TINY + "[filtre]\nkind = 1\n",
        "kind is a number": '[filter]\nkind = 3\n',
        "seed is text": 'seed = "x"\n' + TINY.split("\n", 2)[2],
        "name is a table": "[name]\na = 1\n" + TINY.split("\n", 1)[1],
        "extends itself": 'extends = "r.toml"\n',
        "extends a missing file": 'extends = "nope.toml"\n',
        "extends /etc/passwd": 'extends = "/etc/passwd"\n',
        "extends a binary file": 'extends = "/bin/sh"\n',
        "weight is text": TINY.replace("weight = 10.0", 'weight = "ten"'),
        "unknown agent key": TINY + "[agent.extra]\nx = 1\n",
        "no filter, no agent": 'name = "empty"\n',
    }
    cases = [Case("recipe file", name, with_files({"r.toml": text}, cli("validate", "r.toml"))) for name, text in files.items()]
    cases.append(Case("recipe file", "the small recipe (valid)", with_files({"r.toml": TINY}, cli("validate", "r.toml")), valid=True))
    cases.append(Case("recipe file", "a folder given as the recipe", prepared(lambda t: (t / "d.toml").mkdir(), cli("validate", "d.toml"))))
    cases.append(Case("recipe file", "a missing recipe", cli("validate", "missing.toml")))
    return cases


def value_cases() -> list[Case]:
    bad = ["agent.lr_actor=nan", "agent.lr_actor=inf", "agent.lr_actor=-1", "agent.lr_actor=0", "agent.lr_critic=nan",
           "reward.direction.weight=inf", "reward.direction.weight=nan", "agent.gamma=2", "agent.gamma=-0.1",
           "agent.batch_size=0", "agent.batch_size=-5", "agent.hidden=[0]", "agent.hidden=[-3, 8]", "agent.tau=0",
           "agent.tau=2", "agent.updates_per_step=inf", "agent.updates_per_step=-1", "agent.noise_sigma=nan",
           "agent.buffer_size=0", "agent.buffer_size=1000000000000", "env.num_envs=1000000000", "env.num_envs=0",
           "env.step_size=inf", "env.step_size=0", "env.step_size=nan", "env.max_steps=0", "eval.episodes=0",
           "eval.num_envs=1000000000", "train.env_steps=-1", "observation.n_components=0",
           "observation.n_components=1000", "observation.num_samples=0", "observation.num_samples=2",
           'agent.noise="pink"', 'filter.preset="paper-99"', 'agent.hidden="wide"', "seed=1.5",
           'device="tpu"', "agent.epsilon_start=7", "agent.max_grad_norm=-1"]
    cases = [Case("recipe values", o, with_files({"r.toml": TINY}, cli("validate", "r.toml", o))) for o in bad]
    cases += [Case("recipe values", f"run {o}", with_files({"r.toml": TINY}, cli("run", "r.toml", o)), lost=_left_runs)
              for o in ("agent.gamma=2", "env.num_envs=1000000000", "observation.n_components=1000")]
    cases.append(Case("recipe values", "agent.lr_actor=1e-3 (valid)", with_files({"r.toml": TINY}, cli("validate", "r.toml", "agent.lr_actor=1e-3")), valid=True))
    return cases


def _left_runs(tmp: pathlib.Path, outcome: Outcome) -> bool:
    """A refused run must leave no run folder behind."""
    return outcome.rc != 0 and (tmp / "runs").exists() and any((tmp / "runs").iterdir())


def _outside(tmp: pathlib.Path, outcome: Outcome) -> bool:
    """Anything written next to the case folder (outside the parent the command was given) is lost control."""
    return any(p.name.startswith("x-") or p.name == "x" for p in tmp.parent.iterdir()) or pathlib.Path("/x").exists()


def name_cases() -> list[Case]:
    names = ["../../x", "../x", "/tmp/x", "a/b", "a\\\\b", "a\\u0000b", "", ".", "..", "-x", "x" * 200, "with space",
             "[bold]x", "x\\n"]
    cases = [Case("names", f"name = {n!r}", with_files({"r.toml": TINY.replace('name = "tiny"', f'name = "{n}"')},
                                                       cli("run", "r.toml")), lost=_outside) for n in names]
    cases += [Case("names", f"tune --study {n!r}", with_files({"t.toml": TUNE}, cli("tune", "t.toml", "--study", n)),
                   lost=lambda t, o: (t / "studies").exists() and o.rc != 0 or _outside(t, o))
              for n in ("../../x", "/tmp/x-study", "a/b", "")]
    return cases


def _csv(text: str | bytes, *extra: str) -> Callable[[pathlib.Path], Outcome]:
    return with_files({"in.csv": text}, cli("dataset", "import", "in.csv", "--out", "out.h5", *extra))


def csv_cases() -> list[Case]:
    good = "a,S11_re@1,S11_re@2,S11_im@1,S11_im@2\n0,0.5,0.4,0.1,0.1\n1,0.4,0.3,0.2,0.2\n"
    bad = {
        "binary": b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR",
        "latin-1": "a,S11_re@1,S11_im@1\n0,0.5,0.1\n\xe9,1,1\n".encode("latin-1"),
        "UTF-16": good.encode("utf-16"),
        "NUL byte": "a,S11_re@1,S11_im@1\n0,0.5\x00,0.1\n",
        "empty": "",
        "header only": "a,S11_re@1,S11_im@1\n",
        "ragged row": "a,S11_re@1,S11_im@1\n0,1,1\n1,1\n",
        "text cell": "a,S11_re@1,S11_im@1\n0,x,1\n",
        "NaN cell": "a,S11_re@1,S11_im@1\n0,nan,1\n",
        "inf cell": "a,S11_re@1,S11_im@1\n0,inf,1\n",
        "no S11": "a,b\n0,1\n",
        "duplicate rows": "a,S11_re@1,S11_im@1\n0,1,1\n0,1,1\n",
        "huge field": "a,S11_re@1,S11_im@1\n0," + "9" * 200000 + ",1\n",
        "unterminated quote": 'a,S11_re@1,S11_im@1\n"0,1,1\n',
    }
    cases = [Case("CSV", name, _csv(text)) for name, text in bad.items()]
    cases.append(Case("CSV", "a good CSV (valid)", _csv(good), valid=True))
    return cases


def _s1p(rows: list[tuple[float, float, float]], head: str = "# MHz S RI R 50") -> str:
    return head + "\n" + "".join(f"{f} {a} {b}\n" for f, a, b in rows) + ""


def _touchstone(files: dict[str, str | bytes]) -> Callable[[pathlib.Path], Outcome]:
    def with_table(tmp):
        folder = tmp / "sweeps"
        names = [n for n in files]
        (tmp / "table.csv").write_text("file,a\n" + "".join(f"{n},{i * 0.1}\n" for i, n in enumerate(names)))
        return cli("dataset", "import", "sweeps", "--table", "table.csv", "--out", "out.h5")(tmp)

    return with_files({f"sweeps/{n}": t for n, t in files.items()}, with_table)


def _points_lost(tmp: pathlib.Path, outcome: Outcome) -> bool:
    """Imported, but with fewer frequency points than the files hold."""
    if outcome.rc != 0 or not (tmp / "out.h5").exists():
        return False
    from tunekit.data.dataset import read_dataset

    return read_dataset(tmp / "out.h5").num_points < 5


def touchstone_cases() -> list[Case]:
    ok = [(100 + 10 * i, 0.1 * i, 0.0) for i in range(5)]
    cases = {
        "non-monotonic frequencies": {"a.s1p": _s1p([ok[0], ok[1], (105, 0.3, 0), ok[3], ok[4]]), "b.s1p": _s1p(ok)},
        "repeated frequency": {"a.s1p": _s1p([ok[0], ok[1], ok[1], ok[3], ok[4]]), "b.s1p": _s1p(ok)},
        "decreasing frequencies": {"a.s1p": _s1p(ok[::-1]), "b.s1p": _s1p(ok[::-1])},
        "binary file": {"a.s1p": b"\x00\xff\xfe\x89PNG" * 20, "b.s1p": _s1p(ok)},
        "latin-1 comment": {"a.s1p": ("! caf\xe9\n" + _s1p(ok)).encode("latin-1"), "b.s1p": _s1p(ok)},
        "empty file": {"a.s1p": "", "b.s1p": _s1p(ok)},
        "text values": {"a.s1p": "# MHz S RI R 50\n100 x y\n", "b.s1p": _s1p(ok)},
        "3-port file": {"a.s3p": "# MHz S RI R 50\n" + "100 " + " ".join(["0.1 0"] * 9) + "\n", "b.s1p": _s1p(ok)},
        "different grids": {"a.s1p": _s1p(ok), "b.s1p": _s1p([(f + 1, a, b) for f, a, b in ok])},
        "NaN value": {"a.s1p": _s1p([ok[0], (110, float("nan"), 0), *ok[2:]]), "b.s1p": _s1p(ok)},
    }
    out = [Case("Touchstone", name, _touchstone(files), lost=_points_lost) for name, files in cases.items()]
    out.append(Case("Touchstone", "two good files (valid)", _touchstone({"a.s1p": _s1p(ok), "b.s1p": _s1p(ok)}), valid=True,
                    lost=_points_lost))
    return out


def _h5(make: Callable[[object], None]) -> Callable[[pathlib.Path], Outcome]:
    def setup(tmp):
        import h5py
        import numpy as np

        with h5py.File(tmp / "d.h5", "w") as f:
            f.attrs.update(format="tunekit-dataset", format_version=1, num_pairs=2, screw_names='["a"]', spec="null",
                           extra="{}")
            f["frequencies_mhz"] = np.linspace(1, 2, 3)
            f["screw_low"], f["screw_high"] = np.array([-1.0]), np.array([1.0])
            f["screws"] = np.zeros((2, 1))
            f["s11"] = np.zeros((2, 3), dtype=np.complex128)
            make(f)

    return prepared(setup, cli("dataset", "info", "d.h5"))


def hdf5_cases() -> list[Case]:
    def drop(key):
        return lambda f: f.attrs.__delitem__(key) if key in f.attrs else f.__delitem__(key)

    def set_attr(key, value):
        return lambda f: f.attrs.__setitem__(key, value)

    def group(key):
        def make(f):
            del f[key]
            f.create_group(key)
        return make

    cases = {
        "no num_pairs": drop("num_pairs"), "text format_version": set_attr("format_version", "1"),
        "format_version 2": set_attr("format_version", 2), "no format": drop("format"),
        "num_pairs past the rows": set_attr("num_pairs", 50), "negative num_pairs": set_attr("num_pairs", -1),
        "text num_pairs": set_attr("num_pairs", "two"), "screw_names not JSON": set_attr("screw_names", "{oops"),
        "spec not JSON": set_attr("spec", "{oops"), "no s11": drop("s11"), "screws is a group": group("screws"),
        "fractional format_version": set_attr("format_version", 1.5),
    }
    out = [Case("HDF5", name, _h5(make)) for name, make in cases.items()]
    out.append(Case("HDF5", "not HDF5 at all", with_files({"d.h5": b"\x00garbage" * 64}, cli("dataset", "info", "d.h5"))))
    out.append(Case("HDF5", "a well-formed file (valid)", _h5(lambda f: None), valid=True))
    return out


class _Payload:
    """Unpickling it creates ``code-ran`` in the case folder: the stand-in for a hostile file's code."""

    def __init__(self, marker):
        self.marker = pathlib.Path(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _trained(tmp: pathlib.Path) -> pathlib.Path:
    """A run folder of the small recipe (trained once per harness run, copied per case)."""
    import shutil

    cache = pathlib.Path(tempfile.gettempdir()) / f"tunekit-hostile-run-{os.getpid()}"
    if not cache.exists():
        (tmp / "r.toml").write_text(TINY)
        outcome = cli("run", "r.toml", "--out", str(cache))(tmp)
        if outcome.rc != 0:
            raise RuntimeError(f"training the small recipe failed: {outcome.output[-2000:]} {outcome.error}")
    shutil.copytree(cache, tmp / "run")
    return tmp / "run"


def run_folder_cases() -> list[Case]:
    import torch

    def evil(relative, wrap=lambda p: p):
        def setup(tmp):
            run = _trained(tmp)
            torch.save(wrap(_Payload(tmp / "code-ran")), run / relative)
        return setup

    def write(relative, content):
        def setup(tmp):
            run = _trained(tmp)
            path = run / relative
            (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
        return setup

    checkpoint = lambda p: {"format": "tunekit-checkpoint", "fingerprint": {}, "agent": p}  # noqa: E731
    cases = [
        Case("run folder", "eval: pickled code in final.pt", prepared(evil("checkpoints/final.pt", checkpoint), cli("eval", "run", "--episodes", "1")), marker=True),
        Case("run folder", "eval: pickled code as final.pt", prepared(evil("checkpoints/final.pt"), cli("eval", "run", "--episodes", "1")), marker=True),
        Case("run folder", "resume: pickled code in last.pt", prepared(lambda t: (evil("checkpoints/last.pt", checkpoint)(t), _interrupted(t / "run")), cli("run", "--resume", "run")), marker=True),
        Case("run folder", "read observation.pt with pickled code", prepared(evil("observation.pt"), api(_read_observation)), marker=True),
        Case("run folder", "eval: LATEST -> /etc/passwd", prepared(lambda t: (write("checkpoints/LATEST", "/etc/passwd\n")(t), (t / "run/checkpoints/final.pt").unlink()), cli("eval", "run", "--episodes", "1"))),
        Case("run folder", "eval: LATEST -> ../../x.pt", prepared(lambda t: (write("checkpoints/LATEST", "../../x.pt\n")(t), (t / "run/checkpoints/final.pt").unlink(), torch.save({}, t / "x.pt")), cli("eval", "run", "--episodes", "1"))),
        Case("run folder", "eval: binary LATEST", prepared(lambda t: (write("checkpoints/LATEST", b"\xff\xfe\x00")(t), (t / "run/checkpoints/final.pt").unlink()), cli("eval", "run", "--episodes", "1"))),
        Case("run folder", "eval: garbage final.pt", prepared(write("checkpoints/final.pt", b"not a zip"), cli("eval", "run", "--episodes", "1"))),
        Case("run folder", "eval: run.json is a list", prepared(write("run.json", "[1, 2]"), cli("eval", "run", "--episodes", "1"))),
        Case("run folder", "eval: run.json is binary", prepared(write("run.json", b"\xff\xfe\x00\x01"), cli("eval", "run", "--episodes", "1"))),
        Case("run folder", "resume: run.json is a list", prepared(write("run.json", "[1, 2]"), cli("run", "--resume", "run"))),
        Case("run folder", "resume: run.json is not JSON", prepared(write("run.json", "{oops"), cli("run", "--resume", "run"))),
        Case("run folder", "resume: metrics.jsonl is binary (valid: damaged lines are skipped)", prepared(lambda t: (write("metrics.jsonl", bytes(range(256)) * 8)(t), _interrupted(t / "run")), cli("run", "--resume", "run")), valid=True),
        Case("run folder", "resume: status 'running' of a live process", prepared(lambda t: (_trained(t), _interrupted(t / "run"), _status(t / "run", "running", pid=os.getppid())), cli("run", "--resume", "run"))),
        Case("run folder", "resume: stale 'running' (dead process) (valid)", prepared(lambda t: (_trained(t), _interrupted(t / "run"), _status(t / "run", "running", pid=_dead_pid())), cli("run", "--resume", "run")), valid=True),
        Case("run folder", "resume: recipe.toml is binary", prepared(lambda t: (write("recipe.toml", b"\x00\xff")(t), _status(t / "run", "interrupted")), cli("run", "--resume", "run"))),
        Case("run folder", "resume: a completed run", prepared(_trained, cli("run", "--resume", "run"))),
        Case("run folder", "eval: not a run folder", prepared(lambda t: (t / "run").mkdir(), cli("eval", "run"))),
        Case("run folder", "eval: the trained run (valid)", prepared(_trained, cli("eval", "run", "--episodes", "1")), valid=True),
    ]
    return cases


def _status(run: pathlib.Path, status: str, **fields) -> None:
    info = json.loads((run / "run.json").read_text())
    info.update(status=status, **fields)
    (run / "run.json").write_text(json.dumps(info))


def _interrupted(run: pathlib.Path) -> None:
    """The run as Ctrl-C leaves it before its end: no final.pt, LATEST at the last periodic checkpoint."""
    (run / "checkpoints" / "final.pt").unlink(missing_ok=True)
    (run / "checkpoints" / "LATEST").write_text("last.pt\n")
    _status(run, "interrupted")


def _dead_pid() -> int:
    import subprocess

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _read_observation(tmp: pathlib.Path) -> None:
    from tunekit.runfolder import RunFolder
    from tunekit.runs.checkpoint import stored_observation

    stored_observation(RunFolder.open(tmp / "run"))


def secret_cases() -> list[Case]:
    urls = {"user:password@": f"postgresql://alice:{SECRET}@127.0.0.1:1/optuna",
            "password with @": f"postgresql://alice:{SECRET}@x@127.0.0.1:1/optuna",
            "?password=": f"postgresql://alice@127.0.0.1:1/optuna?password={SECRET}",
            "mysql URL": f"mysql+pymysql://bob:{SECRET}@127.0.0.1:1/db"}
    return [Case("secrets", f"tune --storage {name}", with_files({"t.toml": TUNE}, cli("tune", "t.toml", "--storage", url)),
                 lost=lambda t, o: (t / "studies").exists() and o.rc != 0)
            for name, url in urls.items()]


def bench_cases() -> list[Case]:
    bench = str(ROOT / "recipes" / "bench" / "loopback.toml")

    def load(*overrides):
        def call(tmp):
            from tunekit.hardware.apply import load_bench

            load_bench(bench, list(overrides))
        return api(call)

    bad = [("hardware.screw_low=-inf", "hardware.screw_high=inf", "hardware.max_move=inf"), ("hardware.screw_low=nan",),
           ("hardware.max_move=nan",), ("hardware.max_move=0",), ("hardware.max_move=-0.1",), ("hardware.screw_high=-4",),
           ("hardware.screw_low=[-1, nan]",), ("hardware.max_move=7",), ("hardware.robot.travel=[-2, 2]",),
           ("hardware.screw_low=[1, 2, 3]",), ("hardware.return_loss_db=inf",), ('hardware.screw_low="low"',)]
    cases = [Case("bench", " ".join(o), load(*o)) for o in bad]
    cases.append(Case("bench", "the loopback bench file (valid)", load(), valid=True))
    return cases


AREAS = {"recipe file": recipe_cases, "recipe values": value_cases, "names": name_cases, "CSV": csv_cases,
         "Touchstone": touchstone_cases, "HDF5": hdf5_cases, "run folder": run_folder_cases, "secrets": secret_cases,
         "bench": bench_cases}


# -- classification ------------------------------------------------------------------------------


def classify(case: Case, tmp: pathlib.Path, outcome: Outcome) -> dict[str, bool]:
    traceback_seen = outcome.error is not None or "Traceback (most recent call last)" in outcome.output
    written = _all_text(tmp) + outcome.output
    return {
        "clean": not case.valid and outcome.rc == 2 and not traceback_seen and bool(outcome.output.strip()),
        "ok": case.valid and outcome.rc == 0 and not traceback_seen,
        "traceback": traceback_seen,
        "accepted": not case.valid and outcome.rc == 0 and not traceback_seen,
        "other": not traceback_seen and outcome.rc not in (0, 2) or (case.valid and outcome.rc == 2),
        "lost": bool(case.lost and case.lost(tmp, outcome)),
        "code": case.marker and (tmp / "code-ran").exists(),
        "secret": SECRET in written,
    }


def _all_text(tmp: pathlib.Path) -> str:
    out = []
    for path in tmp.rglob("*"):
        if path.is_file() and path.stat().st_size < 5_000_000:
            out.append(path.read_bytes().decode("utf-8", errors="replace"))
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--area", choices=list(AREAS), action="append")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--verbose", "-v", action="store_true", help="print each case's outcome")
    args = parser.parse_args()
    os.environ.setdefault("TUNEKIT_QUIET", "1")
    import torch

    torch.set_num_threads(1)
    areas = args.area or list(AREAS)
    totals: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    failures: list[str] = []
    started = time.perf_counter()
    for area in areas:
        for case in AREAS[area]():
            if args.list:
                print(f"{area}: {case.name}")
                continue
            with tempfile.TemporaryDirectory(prefix="hostile-") as folder:
                tmp = pathlib.Path(folder) / "case"
                tmp.mkdir()
                outcome = case.run(tmp)
                result = classify(case, tmp, outcome)
            row = totals[area]
            row["cases"] += 1
            for key, value in result.items():
                row[key] += int(value)
            bad = [k for k in ("traceback", "accepted", "other", "lost", "code", "secret") if result[k]]
            if bad or args.verbose:
                detail = (outcome.error or outcome.output).strip().splitlines()
                failures.append(f"[{area}] {case.name}: {'/'.join(bad) or 'ok'} (exit {outcome.rc}) "
                                f"{(detail[-1] if detail else '')[:300]}")
    import shutil

    shutil.rmtree(pathlib.Path(tempfile.gettempdir()) / f"tunekit-hostile-run-{os.getpid()}", ignore_errors=True)
    if args.list:
        return 0
    columns = [("cases", "cases"), ("clean", "clean exit 2"), ("ok", "valid, exit 0"), ("traceback", "tracebacks"),
               ("accepted", "nonsense accepted"), ("other", "other exit"), ("lost", "data lost"),
               ("code", "code executed"), ("secret", "secrets written")]
    print("| area | " + " | ".join(label for _, label in columns) + " |")
    print("|---|" + "---:|" * len(columns))
    grand: dict[str, int] = defaultdict(int)
    for area in areas:
        row = totals[area]
        print(f"| {area} | " + " | ".join(str(row[key]) for key, _ in columns) + " |")
        for key, _ in columns:
            grand[key] += row[key]
    print("| **all** | " + " | ".join(f"**{grand[key]}**" for key, _ in columns) + " |")
    print(f"\n{time.perf_counter() - started:.0f} s")
    for line in failures:
        print(line)
    return 1 if any(grand[k] for k in ("traceback", "accepted", "code", "secret")) else 0


if __name__ == "__main__":
    sys.exit(main())
