"""The page as an operator sees it, in headless Chromium: a loopback apply, a short training, a replay."""

import numpy as np
import pytest

from .conftest import screenshot, wait_for


def text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).text


def plotted(driver, element_id: str) -> dict:
    """What a plot shows: ``{trace name: {"x": [...], "y": [...]}}`` (plotly keeps it on its element)."""
    return driver.execute_script(
        "const gd = document.getElementById(arguments[0]); const out = {};"
        "for (const t of (gd.data || [])) out[t.name] = {x: Array.from(t.x || []), y: Array.from(t.y || [])};"
        "return out;", element_id)


def open_live(driver, server):
    driver.get(server.url)
    wait_for(driver, lambda d: text(d, "connection") == "live", "its event stream connected")


def test_the_page_follows_a_loopback_apply(browser, run_dir, bench_file, loop, tmp_path):
    import skrf

    from tunekit.procedures.apply import apply
    from tunekit.view.live import live_view

    with live_view(port=0) as server:
        open_live(browser, server)
        assert text(browser, "step-count") == "step 0"  # nothing tuned yet
        result = apply(run_dir, bench_file, out=tmp_path / "applied", live=False)
        assert result.status == "tuned"
        final = f"step {result.steps} / 60"
        wait_for(browser, lambda d: text(d, "step-count") == final and text(d, "status") == "tuned", final)
        # every sweep reached the page (the start, one per step, the verification)
        assert int(browser.execute_script("return document.body.dataset.sweepsDrawn")) == result.steps + 2
        shown = plotted(browser, "s11-plot")
        assert {"S11", "S21", "spec mask", "worst in-band"} <= set(shown)
        spec = result.report["spec"]
        assert shown["spec mask"]["x"] == spec["passband_mhz"]
        assert shown["spec mask"]["y"] == [-spec["return_loss_db"]] * 2
        # the trace on the page is the verification sweep, as final.s2p holds it
        network = skrf.Network(str(tmp_path / "applied" / "final.s2p"))
        np.testing.assert_allclose(shown["S11"]["y"], 20 * np.log10(np.abs(network.s[:, 0, 0])), atol=2e-3)
        worst = shown["worst in-band"]
        assert worst["y"][0] == pytest.approx(-result.report["verification"]["worst_return_loss_db"], abs=2e-3)
        assert worst["x"][0] == pytest.approx(result.report["verification"]["worst_frequency_mhz"])
        steps = plotted(browser, "steps-plot")["worst in-band return loss"]
        assert steps["x"] == list(range(1, result.steps + 1))
        np.testing.assert_allclose(steps["y"], [row["worst_return_loss_db"] for row in result.report["history"]], atol=1e-9)
        screws = plotted(browser, "screws-plot")
        np.testing.assert_allclose(screws["position"]["y"], result.report["final_positions"], atol=1e-9)
        assert text(browser, "margin") == f"{result.margin_db:+.2f} dB"
        screenshot(browser, tmp_path / "view-apply.png")


def test_the_page_follows_a_short_training(browser, fresh_plugins, tmp_path):
    from tests.experiment.conftest import tiny
    from tunekit.experiment.runner import run
    from tunekit.runfolder import RunFolder
    from tunekit.view.live import live_view

    recipe = tiny()
    with live_view(port=0) as server:
        open_live(browser, server)
        result = run(recipe, out=tmp_path / "run")
        rows = RunFolder.open(result.folder.path).read_metrics()
        episodes = [r for r in rows if r["type"] == "episode"]
        tests = [r for r in rows if r["type"] == "test"]
        assert episodes and tests
        final = f"episode {episodes[-1]['episode']}, env step {episodes[-1]['env_steps']} of 480 env steps"
        wait_for(browser, lambda d: text(d, "step-count") == final, final)
        shown = plotted(browser, "tests-plot")
        assert shown["test success %"]["x"] == [t["env_steps"] for t in tests]
        assert shown["test success %"]["y"] == pytest.approx([100 * t["success_rate"] for t in tests])
        curves = plotted(browser, "train-plot")
        assert len(curves["training success %"]["x"]) == len(episodes)
        trace = plotted(browser, "s11-plot")  # env 0's unit as it trains, against the spec
        assert {"S11", "spec mask"} <= set(trace) and len(trace["S11"]["y"]) > 10
        screenshot(browser, tmp_path / "view-training.png")


def test_a_finished_apply_replays_step_by_step(browser, run_dir, bench_file, tmp_path):
    from tunekit.procedures.apply import apply
    from tunekit.view.live import FolderView

    result = apply(run_dir, bench_file, out=tmp_path / "applied", live=False)
    sweeps = result.steps + 2
    with FolderView(tmp_path / "applied", port=0) as view:
        browser.get(view.server.url)
        wait_for(browser, lambda d: text(d, "replay-label") == f"sweep {sweeps} of {sweeps}", "the replay controls")
        last = plotted(browser, "s11-plot")["S11"]["y"]
        browser.find_element("id", "replay-prev").click()
        wait_for(browser, lambda d: text(d, "replay-label") == f"sweep {sweeps - 1} of {sweeps} (step {result.steps})",
                 "the sweep of the last step")
        slider = browser.find_element("id", "replay-slider")
        browser.execute_script("arguments[0].value = 0; arguments[0].dispatchEvent(new Event('input'));", slider)
        wait_for(browser, lambda d: text(d, "replay-label") == f"sweep 1 of {sweeps} (step 0)", "the first sweep")
        wait_for(browser, lambda d: "replay: sweep 1" in d.execute_script(
            "return document.getElementById('s11-plot').layout.title.text"), "the first sweep drawn")
        first = plotted(browser, "s11-plot")["S11"]["y"]
        assert first != last  # the unit was detuned at the start, tuned at the end
        start_margin = result.report["history"][0]["margin_db"]  # step 1; the start was worse still
        assert float(text(browser, "margin").split()[0]) < start_margin
        screenshot(browser, tmp_path / "view-replay.png")
