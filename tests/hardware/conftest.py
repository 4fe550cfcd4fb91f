"""Fixtures: a loopback bench (SCPI VNA + GRBL robot on 127.0.0.1, ephemeral ports) per test.

Every client gets short timeouts, so a fault test that goes wrong fails within a second or two
instead of hanging; the servers stop by themselves after a minute whatever happens.
"""

import pytest

from tunekit.hardware.loopback import LoopbackBench

FAST_VNA = {"timeout_s": 0.3, "sweep_timeout_s": 0.5, "open_timeout_s": 0.5, "retries": 1, "retry_delay_s": 0.0}
FAST_ROBOT = {"timeout_s": 0.5, "motion_timeout_s": 1.0, "startup_s": 0.5}


@pytest.fixture(scope="session")
def easy2():
    from tunekit.filters.coupling_matrix import CouplingMatrixFilter

    return CouplingMatrixFilter(preset="easy-2", dtype="float64")


@pytest.fixture
def loop(easy2):
    with LoopbackBench(filter_model=easy2, unit_seed=3, start=[0.3, -0.6], lifetime_s=60) as loopback:
        yield loopback


@pytest.fixture
def make_bench(loop, tmp_path):
    """``make_bench(**overrides)`` -> a connected Bench on the loopback servers, journal in tmp_path."""
    made = []

    def make(vna=None, robot=None, journal=True, connect=True, **bench):
        table = dict(bench)
        table.setdefault("fsync", False)
        if journal:
            table.setdefault("journal", str(tmp_path / "journal"))
        b = loop.bench(vna={**FAST_VNA, **(vna or {})}, robot={**FAST_ROBOT, **(robot or {})}, **table)
        b.resolve_spec()
        if connect:
            b.connect()
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


@pytest.fixture
def bench(make_bench):
    return make_bench()


@pytest.fixture
def make_run(fresh_plugins, tmp_path):
    """``make_run(name, recipe_dict)`` -> a run folder (no training: a classical tuner needs no checkpoint)."""
    from tunekit.recipe import recipe_from_dict
    from tunekit.runfolder import RunFolder

    if "coordinate-search" not in fresh_plugins.registry("agent"):
        import types

        from tunekit.agents.classical import CoordinateSearch
        from tunekit.hookspecs import hookimpl

        plugin = types.SimpleNamespace(register_agents=hookimpl(lambda register: register(CoordinateSearch, "coordinate-search")))
        fresh_plugins.register(plugin, name="test-classical")

    def make(name: str, recipe: dict):
        folder = RunFolder.create(name, root=tmp_path / "runs", out=tmp_path / "runs" / name)
        folder.start(recipe_from_dict({"name": name, "seed": 1, **recipe}), fresh_plugins.versions(), "cpu")
        return folder.path

    return make
