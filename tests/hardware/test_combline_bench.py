"""The second physics on the loopback bench: ``tunekit bench serve --physics combline`` over SCPI and GRBL."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from tunekit.filters.combline import ComblineFilter
from tunekit.hardware.loopback import LoopbackBench

ROOT = Path(__file__).resolve().parents[2]


def test_the_loopback_bench_serves_a_combline_unit_and_its_moves(fresh_plugins):
    model = ComblineFilter(preset="paper-4", dtype="float64")
    with LoopbackBench(physics="combline", preset="paper-4", unit_seed=5, start=[0.3, -0.6, 1.1, -0.2],
                       lifetime_s=60) as loop:
        assert isinstance(loop.model, ComblineFilter) and loop.model.dtype == torch.float64
        bench = loop.bench(vna={"timeout_s": 2.0}, robot={"timeout_s": 2.0})
        bench.resolve_spec()
        bench.connect()
        try:
            units = model.units(torch.tensor([5]))
            for move in (None, np.array([0.25, 0.0, -0.25, 0.1])):
                if move is not None:
                    bench.move(move)
                sweep = bench.measure()
                expected = model.measure(torch.tensor(loop.screws()[None]), units)
                np.testing.assert_allclose(sweep.s11, expected.s11[0].numpy(), atol=1e-6)
                np.testing.assert_allclose(sweep.s21, expected.s21[0].numpy(), atol=1e-6)
            np.testing.assert_allclose(loop.tuned_screws(), units["tuned_screws"][0].numpy())
        finally:
            bench.close()


def test_an_unknown_physics_or_design_names_the_valid_ones(fresh_plugins):
    from tunekit.errors import TunekitError

    with pytest.raises(TunekitError, match="did you mean 'combline'"):
        LoopbackBench(physics="combline-x", lifetime_s=1)
    with pytest.raises(TunekitError, match="unknown combline preset 'easy-2'"):
        LoopbackBench(physics="combline", preset="easy-2", lifetime_s=1)


def written(path: Path) -> bool:
    """The server wrote the whole bench file (its servers listen before it writes)."""
    import tomllib

    try:
        return "robot" in tomllib.loads(path.read_text())["hardware"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return False


def test_bench_serve_physics_combline_answers_a_sweep_over_the_real_protocols(tmp_path, fresh_plugins):
    from tunekit.procedures.apply import load_bench

    path = tmp_path / "bench.toml"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    server = subprocess.Popen([sys.executable, "-m", "tunekit", "bench", "serve", "--physics", "combline", "--preset",
                               "chebyshev-6", "--unit-seed", "2", "--start-seed", "4", "--lifetime", "120", "--write",
                               str(path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while not written(path) and time.monotonic() < deadline:
            assert server.poll() is None, server.stdout.read().decode()
            time.sleep(0.2)
        bench = load_bench(path)
        bench.connect()
        try:
            sweep = bench.measure()
            positions = bench.positions()
        finally:
            bench.close()
    finally:
        server.terminate()
        output = server.communicate(timeout=30)[0].decode()
    assert "unit 2 of 'combline chebyshev-6'" in output, output
    model = ComblineFilter(preset="chebyshev-6", dtype="float64")
    expected = model.measure(torch.tensor(np.asarray(positions)[None]), model.units(torch.tensor([2])))
    assert len(positions) == 11
    np.testing.assert_allclose(sweep.frequencies_mhz, model.frequencies_mhz.numpy())
    # the robot reports its position to 0.001 machine units (6e-6 screw units)
    np.testing.assert_allclose(sweep.s11, expected.s11[0].numpy(), atol=2e-5)


def test_apply_tunes_a_combline_unit_with_a_tuner_set_up_on_the_coupling_matrix_preset(make_run, tmp_path):
    import json

    import tomli_w
    from click.testing import CliRunner

    from tunekit.cli import cli

    run_dir = make_run("matrix-trained", {
        "filter": {"kind": "coupling-matrix", "preset": "paper-4", "dtype": "float64"},
        "observation": {"kind": "s11-db"},
        "agent": {"kind": "coordinate-search", "objective": "soft-worst"},
        "env": {"max_steps": 120},
    })
    model = ComblineFilter(preset="paper-4", dtype="float64")
    tuned = model.units(torch.tensor([8]))["tuned_screws"][0].numpy()
    start = tuned + np.array([0.4, -0.3, 0.3, -0.4])
    with LoopbackBench(filter_model=model, unit_seed=8, start=start, lifetime_s=120) as loop:
        table = loop.bench_table(vna={"timeout_s": 2.0}, robot={"timeout_s": 2.0}, fsync=False)
        for key in ("passband_mhz", "return_loss_db"):  # the spec comes from the run's filter
            table.pop(key)
        bench_file = tmp_path / "bench.toml"
        bench_file.write_text(tomli_w.dumps({"hardware": table}))
        out = tmp_path / "applied"
        result = CliRunner().invoke(cli, ["apply", str(run_dir), "--bench", str(bench_file), "--out", str(out)])
        assert result.exit_code == 0, result.output
        report = json.loads((out / "report.json").read_text())
        assert report["status"] == "tuned" and report["margin_db"] >= 0.5
        final = model.measure(torch.tensor(loop.screws()[None]), loop.unit.units)
        assert float(model.spec.margin_db(final)[0]) >= 0.5  # the unit itself, not only the report, is tuned
