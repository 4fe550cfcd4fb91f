"""tunekit view and production runs, measured: latency to the page, load time of a long run, a batch.

    python benchmarks/bench_view.py [--part latency,load,production] [--units 20] [--load-steps 20000]
                                    [--preset paper-4] [--json out.json]
    python benchmarks/bench_view.py --json benchmarks/results/view.json   # docs/view.md's table (doc_tables.py)

Needs Debian's chromium and chromium-driver (/usr/bin/chromium, /usr/bin/chromedriver) and selenium.
Everything runs on 127.0.0.1: the loopback bench in this process, the page in headless Chromium.

- ``latency``: a loopback ``tunekit apply`` (coordinate search on ``--preset``) with the live view;
  the page (an EventSource beside its own, and a hook on ``Plotly.react``) records when each sweep
  arrives and when the S11 plot is redrawn after it. Latency = page time minus the moment ``apply``
  published the sweep (right after the VNA measurement), same machine clock, ms. Then the first of
  those apply folders in ``tunekit view``: a cold load (fresh browser profile) and a reload.
- ``load``: a bench journal of ``--load-steps`` steps (written with the ``Journal`` class from the
  coupling-matrix filter along a random walk of its screws: the real format, a sweep and a
  Touchstone file per step) and a training run folder of ``--load-steps`` env steps (``tunekit
  run`` of the quick-start recipe). Load = from ``driver.get`` until the page shows the last step
  (DOM text) with its plots drawn; also the ``tunekit view`` start (reading the folder) and the
  state's size.
- ``production``: ``tunekit apply --units N`` through the loopback's handler (a different unit
  per serial): yield, time per unit, report.html size.

``--json PATH`` also writes the figures with the command, the Chromium version and the load average
over the run (benchmarks/doc_tables.py renders docs/view.md's table from them).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--window-size=1300,1000")

HOOK = """
window.benchSweeps = []; window.benchDraws = [];
const t = () => performance.timeOrigin + performance.now();
const es = new EventSource('/api/events?after=' + arguments[0]);
es.onmessage = (m) => { const e = JSON.parse(m.data); if (e.type === 'sweep') window.benchSweeps.push([e.seq, t()]); };
const react = Plotly.react;
Plotly.react = function (id, ...rest) { const out = react.call(this, id, ...rest); if (id === 's11-plot') window.benchDraws.push(t()); return out; };
"""


def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in (*FLAGS, f"--user-data-dir={tempfile.mkdtemp(prefix='tunekit-bench-')}"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)


def wait(driver, condition, timeout_s=600):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(condition)


def coordinate_run(tmp: Path, preset: str, max_steps: int = 200, name: str = "coordinate") -> Path:
    from tunekit.plugins import get_plugins
    from tunekit.recipe import recipe_from_dict
    from tunekit.runfolder import RunFolder

    recipe = recipe_from_dict({"name": "coordinate", "seed": 1,
                               "filter": {"kind": "coupling-matrix", "preset": preset, "dtype": "float64"},
                               "observation": {"kind": "s11-db"}, "agent": {"kind": "coordinate-search", "objective": "worst"},
                               "env": {"max_steps": max_steps}})
    folder = RunFolder.create("coordinate", root=tmp, out=tmp / name)
    folder.start(recipe, get_plugins().versions(), "cpu")
    return folder.path


def bench_file(loop, tmp: Path) -> Path:
    import tomli_w

    table = loop.bench_table(fsync=True)
    for key in ("passband_mhz", "return_loss_db"):
        table.pop(key)
    path = tmp / "bench.toml"
    path.write_text(tomli_w.dumps({"hardware": table}))
    return path


LOADS: list[float] = []


def load_average() -> float:
    """The 1-minute load average now (recorded for the results file)."""
    LOADS.append(os.getloadavg()[0])
    return LOADS[-1]


def pct(values, q):
    return float(np.percentile(values, q)) if values else float("nan")


def latency(tmp: Path, preset: str, repeats: int) -> dict:
    from tunekit.events import watching
    from tunekit.procedures.apply import apply
    from tunekit.hardware.loopback import LoopbackBench
    from tunekit.view.live import live_view

    run = coordinate_run(tmp, preset)
    arrive, draw, steps = [], [], []
    driver = browser()
    try:
        with LoopbackBench(preset=preset, unit_seed=100_001, lifetime_s=900) as loop, live_view(port=0) as server:
            bench = bench_file(loop, tmp)
            driver.get(server.url)
            wait(driver, lambda d: d.find_element("id", "connection").text == "live")
            driver.execute_script(HOOK, server.feed.seq)
            published = []
            with watching(lambda kind, payload: published.append(time.time() * 1e3) if kind == "apply.sweep" else None):
                for k in range(repeats):
                    loop.mount(f"LAT-{k}")
                    result = apply(run, bench, out=tmp / f"latency-{k}", live=False, console=_quiet())
                    print(f"latency run {k}: {result.status} in {result.steps} steps", file=sys.stderr)
                    steps.append(result.steps)
            n = len(published)
            wait(driver, lambda d: d.execute_script("return window.benchSweeps.length") >= n)
            time.sleep(1.0)
            sweeps = driver.execute_script("return window.benchSweeps")
            draws = sorted(driver.execute_script("return window.benchDraws"))
            for t_pub, (_, t_page) in zip(published, sweeps):
                arrive.append(t_page - t_pub)
                later = [d for d in draws if d >= t_page]
                if later:
                    draw.append(later[0] - t_pub)
    finally:
        driver.quit()
    load_average()
    small = page_load(tmp / "latency-0", None, reload=True)
    small["steps"] = steps[0]
    return {"sweeps": len(arrive), "arrive_ms_median": pct(arrive, 50), "arrive_ms_p95": pct(arrive, 95),
            "drawn_ms_median": pct(draw, 50), "drawn_ms_p95": pct(draw, 95), "drawn_ms_max": max(draw) if draw else None,
            "runs": repeats, "steps": steps, "small_folder": small}


def long_journal(path: Path, steps: int, preset: str) -> None:
    """A journal of ``steps`` steps: the real Journal writer, sweeps of the coupling-matrix filter."""
    import torch

    from tunekit.data.dataset import spec_to_dict
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter
    from tunekit.filters.export import write_touchstone
    from tunekit.hardware.journal import Journal

    model = CouplingMatrixFilter(preset=preset, dtype="float64")
    units = model.units(torch.tensor([7]))
    journal = Journal(path, fsync=False, screw_names=list(model.screw_names))
    g = np.random.default_rng(0)
    z = np.zeros(model.num_screws)
    low, high = model.screw_low.numpy(), model.screw_high.numpy()
    journal.record("session", format="tunekit-bench-journal", format_version=1, screw_names=model.screw_names,
                   screw_low=low, screw_high=high, spec=spec_to_dict(model.spec), positions=z)
    for step in range(steps + 1):
        if step:
            delta = g.normal(0, 0.05, z.shape)
            journal.record("move", requested=delta, applied=delta, before=z, after=np.clip(z + delta, low, high))
            z = np.clip(z + delta, low, high)
        sweep = model.measure(torch.as_tensor(z[None]), units)
        worst = float(model.spec.worst_return_loss_db(sweep)[0])
        written = write_touchstone(sweep, journal.touchstone_stem(), positions=z, screw_names=list(model.screw_names))
        touchstone = written.relative_to(journal.folder).as_posix()
        journal.record("measure", positions=z, touchstone=touchstone, worst_return_loss_db=worst,
                       margin_db=worst - model.spec.return_loss_db)
        if step:
            journal.record("note", text="apply step", step=step, margin_db=worst - model.spec.return_loss_db,
                           worst_return_loss_db=worst, positions=z)
    journal.close()


def page_load(path: Path, expect: str | None, reload: bool = False) -> dict:
    """``tunekit view PATH`` in a fresh browser profile: until the page's step counter shows ``expect``
    (``None``: any step after 0); ``reload``: then the same page reloaded (the browser's cache warm)."""
    import urllib.request

    from tunekit.view.live import FolderView

    started = time.perf_counter()
    view = FolderView(path, port=0)
    opened_s = time.perf_counter() - started
    driver = browser()
    try:
        with view:
            state_bytes = len(urllib.request.urlopen(view.server.url + "api/state").read())
            shows = ((lambda text: expect in text) if expect is not None
                     else (lambda text: text.startswith("step ") and not text.startswith("step 0")))
            navigate = "const n = performance.getEntriesByType('navigation')[0]; return [n.domContentLoadedEventEnd, n.loadEventEnd];"
            begin = time.perf_counter()
            driver.get(view.server.url)
            wait(driver, lambda d: shows(d.find_element("id", "step-count").text))
            load_s = time.perf_counter() - begin
            navigation = driver.execute_script(navigate)
            out = {"view_start_s": opened_s, "state_bytes": state_bytes, "page_shows_last_step_s": load_s,
                   "dom_content_loaded_ms": navigation[0], "load_event_ms": navigation[1]}
            if reload:
                begin = time.perf_counter()
                driver.refresh()
                wait(driver, lambda d: shows(d.find_element("id", "step-count").text))
                out["reload_s"] = time.perf_counter() - begin
                out["reload_dom_content_loaded_ms"] = driver.execute_script(navigate)[0]
    finally:
        driver.quit()
    return out


def load(tmp: Path, steps: int, preset: str) -> dict:
    journal = tmp / "long-journal"
    t = time.perf_counter()
    long_journal(journal, steps, preset)
    with open(journal / "journal.jsonl", encoding="utf-8") as handle:
        records = sum(1 for _ in handle)
    out = {"journal_steps": steps, "journal_write_s": time.perf_counter() - t, "journal_records": records,
           "journal_touchstone_files": sum(1 for p in (journal / "touchstone").rglob("*") if p.is_file()),
           "journal": page_load(journal, f"step {steps}")}
    load_average()
    from tunekit.experiment.runner import run
    from tunekit.recipe import load_recipe

    t = time.perf_counter()
    recipe = load_recipe(ROOT / "recipes" / "quickstart.toml", [f"train.env_steps={steps}"])
    result = run(recipe, out=tmp / "run-long", console=_quiet())
    out["run_train_s"] = time.perf_counter() - t
    episodes = [r for r in result.folder.read_metrics() if r["type"] == "episode"]
    out["run_episodes"] = len(episodes)
    out["run"] = page_load(result.folder.path, f"env step {episodes[-1]['env_steps']}")
    return out


def production_part(tmp: Path, units: int, preset: str) -> dict:
    from tunekit.hardware.handler import HandlerClient
    from tunekit.hardware.loopback import LoopbackBench
    from tunekit.procedures.production import production

    run = coordinate_run(tmp, preset, name="coordinate-production")
    with LoopbackBench(preset=preset, lifetime_s=3600) as loop:
        bench = bench_file(loop, tmp)
        t = time.perf_counter()
        result = production(run, bench, units=units, handler=HandlerClient(loop.handler_url()), out=tmp / "batch",
                            live=False, console=_quiet())
        wall = time.perf_counter() - t
    seconds = [u.seconds for u in result.units]
    report = tmp / "batch" / "report.html"
    return {"units": len(result.units), "passed": result.passed, "yield": result.passed / len(result.units),
            "unit_s_mean": statistics.fmean(seconds), "unit_s_median": statistics.median(seconds), "unit_s_max": max(seconds),
            "steps_mean": statistics.fmean(u.steps for u in result.units), "batch_wall_s": wall, "max_steps": 200,
            "failures": [{"serial": u.serial, "status": u.status, "steps": u.steps} for u in result.units if not u.passed],
            "report_html_bytes": report.stat().st_size, "folder_bytes": sum(p.stat().st_size for p in (tmp / "batch").rglob("*") if p.is_file())}


def _quiet():
    from rich.console import Console

    return Console(stderr=True, quiet=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--part", default="latency,load,production")
    parser.add_argument("--units", type=int, default=20)
    parser.add_argument("--load-steps", type=int, default=20_000)
    parser.add_argument("--latency-runs", type=int, default=3)
    parser.add_argument("--preset", default="paper-4")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    for binary in ("/usr/bin/chromium", "/usr/bin/chromedriver"):
        if not Path(binary).exists() and args.part != "production":
            sys.exit(f"{binary} is missing: apt-get install -y --no-install-recommends chromium chromium-driver")
    import subprocess

    import torch

    torch.set_num_threads(1)
    started = time.perf_counter()
    load_average()
    tmp = Path(tempfile.mkdtemp(prefix="tunekit-bench-view-"))
    out: dict = {"preset": args.preset}
    try:
        parts = args.part.split(",")
        if "latency" in parts:
            out["latency"] = latency(tmp, args.preset, args.latency_runs)
            print(json.dumps({"latency": out["latency"]}, indent=1), file=sys.stderr)
        if "production" in parts:
            out["production"] = production_part(tmp, args.units, args.preset)
            load_average()
            print(json.dumps({"production": out["production"]}, indent=1), file=sys.stderr)
        if "load" in parts:
            out["load"] = load(tmp, args.load_steps, args.preset)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load_average()
    version = subprocess.run(["/usr/bin/chromium", "--version"], capture_output=True, text=True).stdout.strip()
    out = {"command": "python benchmarks/bench_view.py " + " ".join(sys.argv[1:]), "chromium": version,
           "threads": torch.get_num_threads(), "cpus": os.cpu_count(), "wall_s": time.perf_counter() - started,
           "load_average": {"min": min(LOADS), "max": max(LOADS), "mean": sum(LOADS) / len(LOADS)}, **out}
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
