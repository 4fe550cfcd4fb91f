"""Hostile input, counted: every case a careless or hostile user might try, and what tunekit did.

    python benchmarks/hostile_input.py            # the table (about 2-4 min on a busy 2-core CPU)
    python benchmarks/hostile_input.py --list     # the cases, one a line
    python benchmarks/hostile_input.py --area csv # one area

Each case runs in a forked child process (so its peak memory is its own and a crash cannot take
the harness down): it writes its files into a fresh temporary folder, runs one ``tunekit`` command
(``tunekit.cli.main``, the console-script entry point) or one Python-API call, and is classified:

- **clean exit 2**: exit code 2 with a one-paragraph message and no traceback;
- **clean exit 1**: a failure the environment causes (a full disk), reported as exit 1 with a
  one-paragraph message; only cases marked ``failure`` may end so;
- **traceback**: an exception escaped the command (or its output holds ``Traceback``);
- **crashes**: the process died (a segfault) or hung past ``CASE_TIMEOUT_S``;
- **nonsense accepted**: exit 0 for input that is invalid;
- **other exit**: any other exit code where invalid input should have been refused;

and, separately, **data lost** (input points dropped silently, files written outside the chosen
folder, a refused start that leaves folders behind, a run folder a full disk left unresumable),
**code executed** (a pickled payload in a run folder ran), **secrets written** (a storage password
reached the output or any file) and **peak MB**, the largest peak resident memory of one case's
process in the area (the harness with torch loaded is most of it; printed below the table). The
targets are zero problems in every column and a peak under 1 GB for every refused input. The
disk-full cases mount a 4 MiB tmpfs and are skipped where the harness may not (not root).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import io
import json
import os
import pathlib
import signal
import subprocess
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
CASE_TIMEOUT_S = 300  # a case still running after this is counted as a crash (hung)
HARNESS_PID = os.getpid()  # names the caches every case process shares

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
hidden_dims = [8]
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
[tune.space."agent.actor_learning_rate"]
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
    failure: bool = False  # the environment fails (a full disk): a clean exit 1 is the right answer
    cleanup: Callable[[pathlib.Path], None] | None = None  # after classifying (unmount a small disk)
    notes: list[str] = field(default_factory=list)


class Skip(Exception):
    """A case this machine cannot run (no small file system can be mounted)."""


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
    bad = ["agent.actor_learning_rate=nan", "agent.actor_learning_rate=inf", "agent.actor_learning_rate=-1", "agent.actor_learning_rate=0", "agent.critic_learning_rate=nan",
           "reward.direction.weight=inf", "reward.direction.weight=nan", "agent.gamma=2", "agent.gamma=-0.1",
           "agent.batch_size=0", "agent.batch_size=-5", "agent.hidden_dims=[0]", "agent.hidden_dims=[-3, 8]", "agent.tau=0",
           "agent.tau=2", "agent.updates_per_step=inf", "agent.updates_per_step=-1", "agent.noise_sigma=nan",
           "agent.buffer_size=0", "agent.buffer_size=1000000000000", "env.num_envs=1000000000", "env.num_envs=0",
           "env.step_size=inf", "env.step_size=0", "env.step_size=nan", "env.max_steps=0", "eval.episodes=0",
           "eval.num_envs=1000000000", "train.env_steps=-1", "observation.n_components=0",
           "observation.n_components=1000", "observation.num_samples=0", "observation.num_samples=2",
           'agent.noise="pink"', 'filter.preset="paper-99"', 'agent.hidden_dims="wide"', "seed=1.5",
           'device="tpu"', "agent.epsilon_start=7", "agent.max_grad_norm=-1"]
    cases = [Case("recipe values", o, with_files({"r.toml": TINY}, cli("validate", "r.toml", o))) for o in bad]
    cases += [Case("recipe values", f"run {o}", with_files({"r.toml": TINY}, cli("run", "r.toml", o)), lost=_left_runs)
              for o in ("agent.gamma=2", "env.num_envs=1000000000", "observation.n_components=1000")]
    cases.append(Case("recipe values", "agent.actor_learning_rate=1e-3 (valid)", with_files({"r.toml": TINY}, cli("validate", "r.toml", "agent.actor_learning_rate=1e-3")), valid=True))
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

    cache = pathlib.Path(tempfile.gettempdir()) / f"tunekit-hostile-run-{HARNESS_PID}"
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
            from tunekit.procedures.apply import load_bench

            load_bench(bench, list(overrides))
        return api(call)

    bad = [("hardware.screw_low=-inf", "hardware.screw_high=inf", "hardware.max_move=inf"), ("hardware.screw_low=nan",),
           ("hardware.max_move=nan",), ("hardware.max_move=0",), ("hardware.max_move=-0.1",), ("hardware.screw_high=-4",),
           ("hardware.screw_low=[-1, nan]",), ("hardware.max_move=7",), ("hardware.robot.travel=[-2, 2]",),
           ("hardware.screw_low=[1, 2, 3]",), ("hardware.return_loss_db=inf",), ('hardware.screw_low="low"',)]
    cases = [Case("bench", " ".join(o), load(*o)) for o in bad]
    cases.append(Case("bench", "the loopback bench file (valid)", load(), valid=True))
    return cases + journal_cases() + apply_report_cases()


_MEASURE = {"seq": 1, "type": "measure", "positions": [0.1, -0.2], "touchstone": "touchstone/000001.s2p"}


def _journal(*records: dict | str | bytes) -> Callable[[pathlib.Path], Outcome]:
    """``read_journal`` of a journal folder holding these lines (dicts as JSON)."""
    def call(tmp: pathlib.Path) -> None:
        from tunekit.hardware.journal import read_journal

        folder = tmp / "journal"
        folder.mkdir()
        lines = [r if isinstance(r, bytes) else (r if isinstance(r, str) else json.dumps(r)).encode() for r in records]
        (folder / "journal.jsonl").write_bytes(b"".join(line + b"\n" for line in lines))
        read_journal(folder)
    return api(call)


def journal_cases() -> list[Case]:
    from tunekit.limits import MAX_LINE_CHARS

    bad = {
        "journal: a record of an unknown type": {**_MEASURE, "type": "teleport"},
        "journal: a record without a type": {"seq": 1},
        "journal: positions as text": {**_MEASURE, "positions": "0.1, -0.2"},
        "journal: a NaN position": '{"seq": 1, "type": "moving", "before": [NaN], "target": [0.1]}',
        "journal: an infinite target": '{"seq": 1, "type": "moving", "before": [0.0], "target": [Infinity]}',
        "journal: a record that is a list": "[1, 2, 3]",
        "journal: touchstone ../../outside.s2p": {**_MEASURE, "touchstone": "../../outside.s2p"},
        "journal: touchstone /etc/passwd": {**_MEASURE, "touchstone": "/etc/passwd"},
        "journal: a line longer than MAX_LINE_CHARS": {"seq": 1, "type": "note", "text": "x" * (MAX_LINE_CHARS + 1)},
        "journal: not UTF-8": b'{"seq": 1, "type": "note", "text": "\xff\xfe"}',
    }
    cases = [Case("bench", name, _journal(record, _MEASURE)) for name, record in bad.items()]
    cases.append(Case("bench", "journal: the last line cut short by a crash (valid)",
                      _journal(_MEASURE, json.dumps(_MEASURE)[:25]), valid=True))
    return cases


_REPORT = {"steps": 2, "status": "fault", "history": [{"step": 1}, {"step": 2}], "sessions": 1, "seconds": 3.5}


def _resume_report(content: dict | str) -> Callable[[pathlib.Path], Outcome]:
    """``tunekit apply --resume`` reading this ``report.json`` back (``_previous_report``)."""
    def call(tmp: pathlib.Path) -> None:
        from tunekit.procedures.apply import _previous_report

        (tmp / "out").mkdir()
        (tmp / "out" / "report.json").write_text(content if isinstance(content, str) else json.dumps(content))
        _previous_report(tmp / "out", resume=True)
    return api(call)


def _report_fills_disk(tmp: pathlib.Path) -> Outcome:
    """apply writes its report after each step; the disk is full at the second."""
    from tunekit.procedures.apply import _write_report

    disk = _mount_small_disk(tmp, "1m")
    report = {"status": "running", "run": "r", "agent": "a", "checkpoint": None, "bench": "b", "dry_run": False,
              "spec": {"return_loss_db": 20.0, "passband_mhz": [740.0, 760.0]}, "steps": 1, "budget": 400,
              "seconds": 0.1, "sessions": 1, "history": [{"step": 1, "margin_db": -3.0, "applied": [0.1, 0.2]}]}
    _write_report(disk, report)
    _fill(disk)
    report["history"] = report["history"] * 400
    return api(lambda tmp: _write_report(disk, {**report, "steps": 400}))(tmp)


def _report_whole(tmp: pathlib.Path, outcome: Outcome) -> bool:
    """Data lost unless the report of the last step still reads back, and --resume can continue from it."""
    from tunekit.errors import TunekitError
    from tunekit.procedures.apply import _previous_report

    try:
        return _previous_report(tmp / "disk", resume=True).steps != 1
    except TunekitError:
        return True


def _apply_through_link(tmp: pathlib.Path) -> Outcome:
    run = _trained(tmp)
    (tmp / "elsewhere").mkdir()
    (run / "apply").symlink_to(tmp / "elsewhere")
    return cli("apply", str(run), "--bench", str(ROOT / "recipes" / "bench" / "loopback.toml"), "--dry-run")(tmp)


def _elsewhere_written(tmp: pathlib.Path, outcome: Outcome) -> bool:
    return any((tmp / "elsewhere").iterdir())


def apply_report_cases() -> list[Case]:
    bad = {
        "report.json: steps as text": {**_REPORT, "steps": "2"},
        "report.json: negative steps": {**_REPORT, "steps": -1},
        "report.json: history an object": {**_REPORT, "history": {"step": 1}},
        "report.json: history of numbers": {**_REPORT, "history": [1, 2]},
        "report.json: an unknown status": {**_REPORT, "status": "exploded"},
        "report.json: no status": {k: v for k, v in _REPORT.items() if k != "status"},
        "report.json: sessions 1.5": {**_REPORT, "sessions": 1.5},
        "report.json: seconds Infinity": json.dumps(_REPORT).replace("3.5", "Infinity"),
        "report.json: a list": "[1, 2]",
        "report.json: not JSON": "{steps: 2",
    }
    cases = [Case("bench", f"apply --resume, {name}", _resume_report(content)) for name, content in bad.items()]
    cases.append(Case("bench", "apply --resume, the report apply wrote (valid)", _resume_report(_REPORT), valid=True))
    cases.append(Case("bench", "apply: RUN_DIR/apply is a link out of the run folder", _apply_through_link,
                      lost=_elsewhere_written))
    cases.append(Case("bench", "apply: the disk fills while the report is written", _report_fills_disk, failure=True,
                      lost=_report_whole, cleanup=_unmount))
    return cases


# -- records read back: run.json, checkpoints, summary.json, study.json ----------------------------


def _edit_json(relative: str, **fields):
    def change(tmp: pathlib.Path) -> None:
        path = tmp / "run" / relative
        data = json.loads(path.read_text())
        data.update(fields)
        path.write_text(json.dumps(data))
    return change


def _steps(*steps):
    def setup(tmp: pathlib.Path) -> None:
        for step in steps:
            step(tmp)
    return setup


def _trained_interrupted(tmp: pathlib.Path) -> None:
    _interrupted(_trained(tmp))


def run_json_cases() -> list[Case]:
    import socket

    here = socket.gethostname()
    resume = cli("run", "--resume", "run")
    evaluate = cli("eval", "run", "--episodes", "1")
    bad = {
        "pid = 10**30 (running here)": dict(status="running", host=here, pid=10**30),
        "pid = -1 (running here)": dict(status="running", host=here, pid=-1),
        "pid = 0 (running here)": dict(status="running", host=here, pid=0),
        "pid = '12' (text)": dict(status="running", host=here, pid="12"),
        "resumes = 'not a list'": dict(resumes="not a list"),
        "resumes = [5]": dict(resumes=[5]),
        "device = 'rm -rf /'": dict(device="rm -rf /"),
        "device = 5": dict(device=5),
        "status = 'paused'": dict(status="paused"),
        "seed = 'x'": dict(seed="x"),
        "overrides = {}": dict(overrides={}),
    }
    cases = [Case("run.json", f"resume: {name}", prepared(_steps(_trained_interrupted, _edit_json("run.json", **fields)),
                                                         resume)) for name, fields in bad.items()]
    cases += [Case("run.json", f"eval: {name}", prepared(_steps(_trained, _edit_json("run.json", **fields)), evaluate))
              for name, fields in bad.items() if "pid" in name or "device" in name]
    big = lambda t: (t / "run" / "run.json").write_text(json.dumps({"pad": "x" * (65 << 20)}))  # noqa: E731
    cases.append(Case("run.json", "eval: run.json of 65 MiB", prepared(_steps(_trained, big), evaluate)))
    cases.append(Case("run.json", "resume: an interrupted run (valid)", prepared(_trained_interrupted, resume), valid=True))
    return cases


def _checkpoint_edit(relative: str, change):
    def setup(tmp: pathlib.Path) -> None:
        import torch

        from tunekit.safety import load_tensors

        path = tmp / "run" / relative
        state = load_tensors(path, "checkpoint")
        change(state)
        torch.save(state, path)
    return setup


def _zip_bomb(path: pathlib.Path, declared: int = 2 << 30) -> None:
    """A ``.pt``-named zip of one deflated record of ``declared`` zero bytes (a few MB on disk), made once."""
    import shutil
    import zipfile

    cache = pathlib.Path(tempfile.gettempdir()) / f"tunekit-hostile-bomb-{HARNESS_PID}-{declared}.pt"
    if not cache.exists():
        with zipfile.ZipFile(cache, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
            with archive.open("archive/data.pkl", "w", force_zip64=True) as handle:
                block = bytes(16 << 20)
                for _ in range(declared // len(block)):
                    handle.write(block)
    shutil.copy(cache, path)


def _outside_untouched(name: str):
    """Data lost when the file or folder outside the run folder that a link points at was written."""
    def lost(tmp: pathlib.Path, outcome: Outcome) -> bool:
        target = tmp / name
        if target.is_dir():
            return sorted(p.name for p in target.iterdir()) != sorted((tmp / f"{name}.before").read_text().split())
        return target.read_text() != "untouched\n"
    return lost


def _link_out(relative: str, name: str):
    def setup(tmp: pathlib.Path) -> None:
        import shutil

        inside, outside = tmp / "run" / relative, tmp / name
        if inside.is_dir():
            shutil.move(inside, outside)
            (tmp / f"{name}.before").write_text("\n".join(sorted(p.name for p in outside.iterdir())))
        else:
            inside.unlink(missing_ok=True)
            outside.write_text("untouched\n")
        inside.symlink_to(outside)
    return setup


def checkpoint_cases() -> list[Case]:
    import torch

    resume = cli("run", "--resume", "run")
    evaluate = cli("eval", "run", "--episodes", "1")
    last, final = "checkpoints/last.pt", "checkpoints/final.pt"
    changes = {
        "fingerprint is a string": lambda s: s.__setitem__("fingerprint", "a string"),
        "fingerprint is {}": lambda s: s.__setitem__("fingerprint", {}),
        "fingerprint.num_screws = '2'": lambda s: s["fingerprint"].__setitem__("num_screws", "2"),
        "fingerprint.filter without kind": lambda s: s["fingerprint"].__setitem__("filter", {"preset": "easy-2"}),
        "format = 2": lambda s: s.__setitem__("format", 2),
        "no agent": lambda s: s.pop("agent"),
        "no loop, no rng": lambda s: (s.pop("loop"), s.pop("rng")),
        "loop.env_steps = -3": lambda s: s["loop"].__setitem__("env_steps", -3),
        "loop.tests = 'x'": lambda s: s["loop"].__setitem__("tests", "x"),
        "agent weights of another shape": lambda s: s["agent"]["actor"].__setitem__("0.weight", torch.zeros(3, 3)),
        "rng state of the wrong type": lambda s: s["rng"].__setitem__("torch", torch.zeros(3)),
    }
    cases = [Case("checkpoint", f"resume: {name}", prepared(_steps(_trained_interrupted, _checkpoint_edit(last, change)),
                                                           resume)) for name, change in changes.items()]
    cases += [Case("checkpoint", f"eval: {name}", prepared(_steps(_trained, _checkpoint_edit(final, changes[name])),
                                                          evaluate))
              for name in ("fingerprint is a string", "fingerprint is {}", "no agent", "agent weights of another shape")]
    cases += [
        Case("checkpoint", "resume: checkpoints/ is a link out of the run folder",
             prepared(_steps(_trained_interrupted, _link_out("checkpoints", "elsewhere")), resume),
             lost=_outside_untouched("elsewhere")),
        Case("checkpoint", "resume: metrics.jsonl is a link out of the run folder",
             prepared(_steps(_trained_interrupted, _link_out("metrics.jsonl", "victim.txt")), resume),
             lost=_outside_untouched("victim.txt")),
        Case("checkpoint", "eval: observation.pt is a link out of the run folder",
             prepared(_steps(_trained, _link_out("observation.pt", "victim.txt")), evaluate),
             lost=_outside_untouched("victim.txt")),
        Case("checkpoint", "eval: final.pt is a zip bomb (2 GiB declared)",
             prepared(_steps(_trained, lambda t: _zip_bomb(t / "run" / final)), evaluate)),
        Case("checkpoint", "resume: an interrupted run (valid)", prepared(_trained_interrupted, resume), valid=True),
    ]
    return cases


def _read_summary(tmp: pathlib.Path) -> None:
    from tunekit.runfolder import RunFolder

    RunFolder.open(tmp / "run").read_summary()


def _study(content: str | bytes) -> Callable[[pathlib.Path], Outcome]:
    def setup(tmp: pathlib.Path) -> None:
        (tmp / "studies" / "s").mkdir(parents=True)
        (tmp / "studies" / "s" / "study.db").write_bytes(b"")
        (tmp / "studies" / "s" / "study.json").write_bytes(content if isinstance(content, bytes) else content.encode())
    return prepared(setup, cli("tune", "show", "studies/s"))


def summary_study_cases() -> list[Case]:
    summaries = {"eval = [1]": {"eval": [1]}, "eval.success_rate = 2": {"eval": {"success_rate": 2}},
                 "train.env_steps = -5": {"train": {"env_steps": -5}}, "results = 'x'": {"results": "x"},
                 "a list": [1, 2]}
    cases = [Case("summary, study", f"summary.json: {name}",
                  prepared(_steps(_trained, lambda t, c=content: (t / "run" / "summary.json").write_text(json.dumps(c))),
                           api(_read_summary))) for name, content in summaries.items()]
    cases.append(Case("summary, study", "summary.json: binary",
                      prepared(_steps(_trained, lambda t: (t / "run" / "summary.json").write_bytes(b"\xff\x00")),
                               api(_read_summary))))
    cases.append(Case("summary, study", "summary.json of the trained run (valid)", prepared(_trained, api(_read_summary)),
                      valid=True))
    studies = {"not JSON": "{oops", "a list": "[1]", "binary": b"\xff\xfe\x00", "study = '../../x'": '{"study": "../../x"}',
               "objectives = 'x'": '{"study": "s", "objectives": "x"}', "trials = 0": '{"study": "s", "trials": 0}',
               "overrides = 'seed=1'": '{"study": "s", "overrides": "seed=1"}'}
    cases += [Case("summary, study", f"tune show: study.json {name}", _study(content)) for name, content in studies.items()]

    def read_study(tmp):
        from tunekit.procedures.tune import read_study_info

        (tmp / "study.json").write_text(json.dumps({"study": "s", "recipe": "r.toml", "overrides": [], "trials": 2,
                                                    "objectives": [{"metric": "eval.success_rate"}]}))
        read_study_info(tmp)

    cases.append(Case("summary, study", "study.json tunekit wrote (valid)", api(read_study), valid=True))
    return cases


# -- resource limits ------------------------------------------------------------------------------


def _hidden_file(layers: int) -> str:
    return TINY.replace("hidden_dims = [8]", "hidden_dims = [" + ", ".join(["8"] * layers) + "]")


def _touchstone_points(points: int) -> Callable[[pathlib.Path], None]:
    def setup(tmp: pathlib.Path) -> None:
        (tmp / "sweeps").mkdir()
        with open(tmp / "sweeps" / "a.s1p", "w") as handle:
            handle.write("# MHz S RI R 50\n")
            handle.writelines(f"{100 + k * 1e-3:.3f} 0.1 0.0\n" for k in range(points))
        (tmp / "table.csv").write_text("file,a\na.s1p,0.1\n")
    return setup


def _csv_points(points: int) -> Callable[[pathlib.Path], None]:
    def setup(tmp: pathlib.Path) -> None:
        header = ["a", *(f"S11_dB@{100 + k * 1e-3:.3f}" for k in range(points))]
        (tmp / "in.csv").write_text(",".join(header) + "\n" + ",".join(["0"] * len(header)) + "\n")
    return setup


def _hdf5_declaring(tmp: pathlib.Path) -> None:
    import h5py
    import numpy as np

    with h5py.File(tmp / "d.h5", "w") as f:
        f.attrs.update(format="tunekit-dataset", format_version=1, num_pairs=1_000_000, screw_names='["a"]',
                       spec="null", extra="{}")
        f["frequencies_mhz"] = np.linspace(1, 2, 1000)
        f["screw_low"], f["screw_high"] = np.array([-1.0]), np.array([1.0])
        f.create_dataset("screws", shape=(1_000_000, 1), dtype=np.float64, chunks=(4096, 1))
        f.create_dataset("s11", shape=(1_000_000, 1000), dtype=np.complex128, chunks=(64, 1000))


def resource_cases() -> list[Case]:
    validate = cli("validate", "r.toml")
    cases = [
        Case("resources", "agent.hidden_dims of 10**6 layers (file)", with_files({"r.toml": _hidden_file(10**6)}, validate)),
        Case("resources", "run: agent.hidden_dims of 10**6 layers", with_files({"r.toml": _hidden_file(10**6)}, cli("run", "r.toml")),
             lost=_left_runs),
        Case("resources", "agent.hidden_dims of 17 layers", with_files({"r.toml": _hidden_file(17)}, validate)),
        Case("resources", "agent.hidden_dims = [5000]", with_files({"r.toml": TINY}, cli("validate", "r.toml", "agent.hidden_dims=[5000]"))),
        Case("resources", "agent.hidden_dims = [4096, 4096, 4096]",
             with_files({"r.toml": TINY}, cli("validate", "r.toml", "agent.hidden_dims=[4096, 4096, 4096]"))),
        Case("resources", "train.env_steps = 10**18",
             with_files({"r.toml": TINY}, cli("validate", "r.toml", "train.env_steps=1000000000000000000"))),
        Case("resources", "eval.unit_seeds = []", with_files({"r.toml": TINY}, cli("validate", "r.toml", "eval.unit_seeds=[]"))),
        Case("resources", "eval.unit_seeds of 10**5 seeds",
             with_files({"r.toml": TINY + "unit_seeds = [" + ", ".join(map(str, range(10**5))) + "]\n"}, validate)),
        Case("resources", "a 5 MiB recipe", with_files({"r.toml": "# " + "x" * (5 << 20) + "\n" + TINY}, validate)),
        Case("resources", "Touchstone of 10**6 points",
             prepared(_touchstone_points(10**6), cli("dataset", "import", "sweeps", "--table", "table.csv", "--out", "o.h5"))),
        Case("resources", "CSV of 200,000 points", prepared(_csv_points(200_000), cli("dataset", "import", "in.csv", "--out", "o.h5"))),
        Case("resources", "CSV header of 10**6 points (a 16 MB line)",
             prepared(_csv_points(10**6), cli("dataset", "import", "in.csv", "--out", "o.h5"))),
        Case("resources", "HDF5 declaring 15 GiB it never stored", prepared(_hdf5_declaring, cli("dataset", "info", "d.h5"))),
        Case("resources", ".pt zip bomb read as an observation fit (2 GiB declared)",
             prepared(_steps(_trained, lambda t: _zip_bomb(t / "run" / "observation.pt")), api(_read_observation))),
        Case("resources", "agent.hidden_dims = [300, 600] (valid)",
             with_files({"r.toml": TINY}, cli("validate", "r.toml", "agent.hidden_dims=[300, 600]")), valid=True),
        Case("resources", "Touchstone of 100,001 points (valid)",
             prepared(_steps(_touchstone_points(100_001), lambda t: (t / "sweeps" / "b.s1p").write_text(
                 (t / "sweeps" / "a.s1p").read_text().replace(" 0.1 0.0", " 0.2 0.0")),
                 lambda t: (t / "table.csv").write_text("file,a\na.s1p,0.1\nb.s1p,0.2\n")),
                 cli("dataset", "import", "sweeps", "--table", "table.csv", "--out", "o.h5")), valid=True),
    ]
    return cases


# -- a full disk ------------------------------------------------------------------------------------


def _mount_small_disk(tmp: pathlib.Path, size: str = "4m") -> pathlib.Path:
    disk = tmp / "disk"
    disk.mkdir(exist_ok=True)
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(disk)], capture_output=True,
                              timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        raise Skip(f"cannot mount a small file system: {exc}") from None
    if done.returncode != 0:
        raise Skip(f"cannot mount a small file system: {done.stderr.decode(errors='replace').strip()}")
    return disk


def _unmount(tmp: pathlib.Path) -> None:
    if (tmp / "disk").is_mount():
        subprocess.run(["umount", "-l", str(tmp / "disk")], capture_output=True, timeout=30)


def _fill(disk: pathlib.Path, leave: int = 0) -> None:
    import shutil

    with open(disk / ".filler", "ab", buffering=0) as handle:
        try:
            while shutil.disk_usage(disk).free > leave:
                handle.write(bytes(min(1 << 16, max(shutil.disk_usage(disk).free - leave, 1))))
        except OSError as exc:
            if exc.errno != errno.ENOSPC:
                raise


def _release(disk: pathlib.Path) -> None:
    (disk / ".filler").unlink(missing_ok=True)


def _run_fills_disk(tmp: pathlib.Path) -> Outcome:
    from tunekit.runfolder import RunFolder

    disk = _mount_small_disk(tmp)
    (tmp / "r.toml").write_text(TINY.replace("env_steps = 20", "env_steps = 40"))
    save = RunFolder.save_checkpoint

    def save_then_fill(self, state, tag):
        path = save(self, state, tag)
        RunFolder.save_checkpoint = save
        _fill(disk)
        return path

    RunFolder.save_checkpoint = save_then_fill  # this case's own process: nothing else sees it
    return cli("run", "r.toml", "--out", str(disk / "run"))(tmp)


def _resume_on_full_disk(tmp: pathlib.Path) -> Outcome:
    import shutil

    disk = _mount_small_disk(tmp)
    _trained(tmp)
    _interrupted(tmp / "run")
    shutil.copytree(tmp / "run", disk / "run")
    (tmp / "before.json").write_text(json.dumps({str(p.relative_to(disk)): p.read_bytes().hex()
                                                  for p in (disk / "run").rglob("*") if p.is_file()}))
    _fill(disk)
    return cli("run", "--resume", str(disk / "run"))(tmp)


def _resumable(tmp: pathlib.Path, outcome: Outcome) -> bool:
    """Data lost unless, once the disk has room, the run resumes to completion."""
    disk = tmp / "disk"
    if not (disk / "run").exists():
        return False
    if (tmp / "before.json").exists():
        before = json.loads((tmp / "before.json").read_text())
        now = {str(p.relative_to(disk)): p.read_bytes().hex() for p in (disk / "run").rglob("*") if p.is_file()}
        if now != before:
            return True
    _release(disk)
    again = cli("run", "--resume", str(disk / "run"))(tmp)
    return again.rc != 0


def _import_fills_disk(race: bool) -> Callable[[pathlib.Path], Outcome]:
    def run(tmp: pathlib.Path) -> Outcome:
        import numpy as np

        disk = _mount_small_disk(tmp)
        rng = np.random.default_rng(0)
        grid = np.linspace(700.0, 760.0, 400)
        lines = [",".join(["a", "b", *(f"S11_re@{f:.4f}" for f in grid), *(f"S11_im@{f:.4f}" for f in grid)])]
        lines += [",".join(f"{v:.6f}" for v in [k * 0.01, -k * 0.01, *rng.uniform(-0.5, 0.5, 800)]) for k in range(400)]
        (tmp / "in.csv").write_text("\n".join(lines) + "\n")
        _fill(disk, leave=1 << 20)
        if race:  # the disk fills between the free-space check and the HDF5 write
            import tunekit.data.dataset as dataset

            dataset.check_free_space = lambda *args, **kwargs: None
        return cli("dataset", "import", "in.csv", "--out", str(disk / "out.h5"))(tmp)
    return run


def _sample_fills_disk(tmp: pathlib.Path) -> Outcome:
    disk = _mount_small_disk(tmp)
    (tmp / "r.toml").write_text('seed = 1\n[filter]\nkind = "coupling-matrix"\npreset = "easy-2"\n')
    _fill(disk, leave=600 << 10)
    return cli("dataset", "sample", "r.toml", "--pairs", "4000", "--chunk", "256", "--out", str(disk / "s.h5"))(tmp)


def _left_on_disk(tmp: pathlib.Path, outcome: Outcome) -> bool:
    """Data lost when a refused import left a file, or a partly sampled set does not read back."""
    disk = tmp / "disk"
    left = [p.name for p in disk.iterdir() if p.name != ".filler"]
    if "s.h5" in left:
        from tunekit.data.dataset import read_dataset

        try:
            read_dataset(disk / "s.h5")
        except Exception:  # noqa: BLE001
            return True
        return False
    return bool(left)


def disk_cases() -> list[Case]:
    return [
        Case("disk full", "run: the disk fills after the first checkpoint", _run_fills_disk, failure=True,
             lost=_resumable, cleanup=_unmount),
        Case("disk full", "resume on a full disk", _resume_on_full_disk, failure=True, lost=_resumable, cleanup=_unmount),
        Case("disk full", "dataset import onto a full disk", _import_fills_disk(race=False), failure=True,
             lost=_left_on_disk, cleanup=_unmount),
        Case("disk full", "dataset import: the disk fills during the HDF5 write", _import_fills_disk(race=True),
             failure=True, lost=_left_on_disk, cleanup=_unmount),
        Case("disk full", "dataset sample: the disk fills between chunks", _sample_fills_disk, failure=True,
             lost=_left_on_disk, cleanup=_unmount),
    ]


AREAS = {"recipe file": recipe_cases, "recipe values": value_cases, "names": name_cases, "CSV": csv_cases,
         "Touchstone": touchstone_cases, "HDF5": hdf5_cases, "run folder": run_folder_cases, "run.json": run_json_cases,
         "checkpoint": checkpoint_cases, "summary, study": summary_study_cases, "resources": resource_cases,
         "disk full": disk_cases, "secrets": secret_cases, "bench": bench_cases}


# -- classification ------------------------------------------------------------------------------


def classify(case: Case, tmp: pathlib.Path, outcome: Outcome) -> dict[str, bool]:
    traceback_seen = outcome.error is not None or "Traceback (most recent call last)" in outcome.output
    written = _all_text(tmp) + outcome.output
    message = not traceback_seen and bool(outcome.output.strip())
    return {
        "clean": not case.valid and not case.failure and outcome.rc == 2 and message,
        "failed": case.failure and outcome.rc == 1 and message,
        "ok": case.valid and outcome.rc == 0 and not traceback_seen,
        "traceback": traceback_seen,
        "crash": False,
        "accepted": not case.valid and outcome.rc == 0 and not traceback_seen,
        "other": not traceback_seen and outcome.rc not in (0, 1 if case.failure else 2) or (case.valid and outcome.rc == 2),
        "lost": bool(case.lost and case.lost(tmp, outcome)),
        "code": case.marker and (tmp / "code-ran").exists(),
        "secret": SECRET in written,
    }


def _all_text(tmp: pathlib.Path) -> str:
    out = []
    for path in tmp.rglob("*"):
        if path.is_file() and not path.is_symlink() and path.stat().st_size < 5_000_000:
            out.append(path.read_bytes().decode("utf-8", errors="replace"))
    return "\n".join(out)


def run_case(case: Case, tmp: pathlib.Path) -> dict:
    """Run and classify one case in the empty folder ``tmp``: ``{"result", "rc", "detail"}`` or ``{"skipped"}``."""
    try:
        try:
            outcome = case.run(tmp)
        except Skip as exc:
            return {"skipped": str(exc)}
        result = classify(case, tmp, outcome)
    finally:
        if case.cleanup is not None:
            case.cleanup(tmp)
    detail = (outcome.error or outcome.output).strip().splitlines()
    return {"result": result, "rc": outcome.rc, "detail": (detail[-1] if detail else "")[:300]}


def run_isolated(case: Case) -> tuple[dict, float]:
    """``run_case`` in a forked child: its result and the child's peak resident memory (MB). A child that dies
    (a segfault) or outlives ``CASE_TIMEOUT_S`` is a crash; its folder (and small disk) is removed all the same."""
    import shutil

    folder = pathlib.Path(tempfile.mkdtemp(prefix="hostile-"))
    tmp = folder / "case"
    tmp.mkdir()
    try:
        return _in_child(case, tmp)
    finally:
        _unmount(tmp)
        shutil.rmtree(folder, ignore_errors=True)


def _in_child(case: Case, tmp: pathlib.Path) -> tuple[dict, float]:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the case's own process
        os.close(read)
        signal.alarm(CASE_TIMEOUT_S)
        try:
            out = run_case(case, tmp)
        except BaseException:  # noqa: BLE001  (the harness itself failed on this case)
            out = {"result": {"traceback": True}, "rc": None, "detail": traceback.format_exc().strip().splitlines()[-1]}
        with os.fdopen(write, "wb") as handle:
            handle.write(json.dumps(out).encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read, "rb") as handle:
        data = handle.read()
    _, status, usage = os.wait4(pid, 0)
    peak_mb = usage.ru_maxrss / 1024  # kB on Linux
    if not data:
        how = f"killed by signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"exit {os.WEXITSTATUS(status)}"
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGALRM:
            how = f"hung past {CASE_TIMEOUT_S} s"
        return {"result": {"crash": True}, "rc": None, "detail": f"the case's process died ({how})"}, peak_mb
    return json.loads(data), peak_mb


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--area", choices=list(AREAS), action="append")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--verbose", "-v", action="store_true", help="print each case's outcome")
    args = parser.parse_args()
    os.environ.setdefault("TUNEKIT_QUIET", "1")
    import torch

    torch.set_num_threads(1)
    import tunekit.cli  # noqa: F401  (loaded once here, shared by every case's process)

    areas = args.area or list(AREAS)
    totals: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(int))
    failures: list[str] = []
    skipped: list[str] = []
    started = time.perf_counter()
    baseline_mb = _resident_mb()
    for area in areas:
        for case in AREAS[area]():
            if args.list:
                print(f"{area}: {case.name}")
                continue
            out, peak_mb = run_isolated(case)
            if "skipped" in out:
                skipped.append(f"[{area}] {case.name}: skipped ({out['skipped']})")
                continue
            result = {key: bool(out["result"].get(key, False)) for key in KEYS}
            row = totals[area]
            row["cases"] += 1
            row["peak"] = max(row["peak"], peak_mb)
            for key, value in result.items():
                row[key] += int(value)
            bad = [k for k in PROBLEMS if result[k]]
            if not case.valid and peak_mb > 1024:
                bad.append(f"peak {peak_mb:.0f} MB")
            if bad or args.verbose:
                failures.append(f"[{area}] {case.name}: {'/'.join(bad) or 'ok'} (exit {out['rc']}, {peak_mb:.0f} MB) "
                                f"{out['detail']}")
    import shutil

    for leftover in pathlib.Path(tempfile.gettempdir()).glob(f"tunekit-hostile-*-{HARNESS_PID}*"):
        shutil.rmtree(leftover, ignore_errors=True) if leftover.is_dir() else leftover.unlink(missing_ok=True)
    if args.list:
        return 0
    columns = [("cases", "cases"), ("clean", "clean exit 2"), ("failed", "clean exit 1"), ("ok", "valid, exit 0"),
               ("traceback", "tracebacks"), ("crash", "crashes"), ("accepted", "nonsense accepted"),
               ("other", "other exit"), ("lost", "data lost"), ("code", "code executed"), ("secret", "secrets written"),
               ("peak", "peak MB")]
    print("| area | " + " | ".join(label for _, label in columns) + " |")
    print("|---|" + "---:|" * len(columns))
    grand: dict[str, float] = defaultdict(int)
    for area in areas:
        row = totals[area]
        print(f"| {area} | " + " | ".join(f"{row[key]:.0f}" for key, _ in columns) + " |")
        for key, _ in columns:
            grand[key] = max(grand[key], row[key]) if key == "peak" else grand[key] + row[key]
    print("| **all** | " + " | ".join(f"**{grand[key]:.0f}**" for key, _ in columns) + " |")
    print(f"\n{time.perf_counter() - started:.0f} s; each case in its own process, forked from the harness at "
          f"{baseline_mb:.0f} MB resident (torch and tunekit loaded)")
    for line in [*failures, *skipped]:
        print(line)
    return 1 if any(grand[k] for k in PROBLEMS) else 0


KEYS = ("clean", "failed", "ok", "traceback", "crash", "accepted", "other", "lost", "code", "secret")
PROBLEMS = ("traceback", "crash", "accepted", "other", "lost", "code", "secret")


def _resident_mb() -> float:
    try:
        for line in pathlib.Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


if __name__ == "__main__":
    sys.exit(main())
