"""The example third-party plugin: installed as its own distribution, found through its entry point,
passing the contract checks, and its recipe trains.

The test installs ``plugins/tunekit-lc-ladder`` (editable, no dependencies, no build isolation, so
no network) when it is not installed yet; ``.ci/run`` installs it up front.
"""

import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "plugins" / "tunekit-lc-ladder"
RECIPE = PLUGIN / "recipes" / "lc-ladder.toml"


@pytest.fixture(scope="module")
def installed():
    try:
        importlib.metadata.distribution("tunekit-lc-ladder")
    except importlib.metadata.PackageNotFoundError:
        done = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "-e",
                               str(PLUGIN)], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"pip install -e {PLUGIN} failed:\n{done.stdout}\n{done.stderr}"
        importlib.invalidate_caches()
    return importlib.metadata.distribution("tunekit-lc-ladder")


@pytest.fixture
def autoloaded(installed, monkeypatch):
    """The process-wide plugins loaded with entry-point autoloading on, as a user's shell has them."""
    from tunekit import plugins

    monkeypatch.delenv("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    plugins.reset_plugins()
    yield plugins.get_plugins()
    plugins.reset_plugins()


def tunekit(*args):
    from click.testing import CliRunner

    from tunekit.cli import cli

    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_the_entry_point_is_found_with_autoload_on(autoloaded, installed):
    component = autoloaded.registry("filter").get("lc-ladder")
    assert component.owner == "tunekit-lc-ladder"
    assert autoloaded.distributions["lc-ladder"] == ("tunekit-lc-ladder", installed.version)


def test_tunekit_plugins_lists_it(autoloaded):
    done = tunekit("plugins", "--json")
    assert done.exit_code == 0, done.output
    listed = {p["name"]: p for p in json.loads(done.stdout)["plugins"]}
    assert listed["lc-ladder"]["distribution"] == "tunekit-lc-ladder"
    assert listed["lc-ladder"]["components"] == {"filter": ["lc-ladder"]}


def test_it_passes_the_contract_checks(installed):
    import tunekit_lc_ladder
    from tunekit.testing import check_filter_model, check_plugin

    check_filter_model(tunekit_lc_ladder.LCLadderFilter)
    assert check_plugin(tunekit_lc_ladder) == {"filter": ["lc-ladder"]}


def test_its_recipe_trains_with_a_tiny_budget(autoloaded, tmp_path):
    done = tunekit("run", str(RECIPE), "env.num_envs=4", "train.env_steps=128", "agent.num_steps_per_env=8",
                   "train.eval_every_episodes=1000", "eval.episodes=4", "eval.num_envs=4", "--out", str(tmp_path / "run"))
    assert done.exit_code == 0, done.output[-3000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert 'kind = "lc-ladder"' in (tmp_path / "run" / "recipe.toml").read_text()
    assert summary["eval"]["episodes"] == 4
