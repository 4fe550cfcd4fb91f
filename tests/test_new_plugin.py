"""``tunekit new-plugin NAME`` writes a package that installs, passes its contract test and trains.

The package is pip-installed (no dependencies, no build isolation, so no network) into a folder
of its own under tmp_path, not into the shared environment, and used from subprocesses that put
that folder on the path: its entry point is found there as in a user's environment.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from tunekit.cli import cli
from tunekit.errors import TunekitError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    """(package folder, site folder it is installed into, environment that sees it)."""
    base = tmp_path_factory.mktemp("new-plugin")
    result = CliRunner().invoke(cli, ["new-plugin", "my-cavity", "--out", str(base / "tunekit-my-cavity")])
    assert result.exit_code == 0, result.output
    package, site = base / "tunekit-my-cavity", base / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                           "--target", str(site), str(package)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"pip install of the generated plugin failed:\n{done.stdout}\n{done.stderr}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    env.pop("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", None)  # found through its entry point, as installed
    return package, site, env


def test_it_writes_the_package_layout(plugin):
    package, _, _ = plugin
    files = {str(p.relative_to(package)) for p in package.rglob("*") if p.is_file()}  # + pip's build/, egg-info/
    assert files >= {"README.md", "pyproject.toml", "recipes/my-cavity.toml", "src/tunekit_my_cavity/__init__.py",
                     "src/tunekit_my_cavity/filter.py", "tests/test_my_cavity.py"}
    assert '[project.entry-points.tunekit]\nmy-cavity = "tunekit_my_cavity"' in (package / "pyproject.toml").read_text()


def test_its_contract_test_passes(plugin):
    package, _, env = plugin
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(package / "tests")],
                          capture_output=True, text=True, env=env, cwd=package, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2 passed" in done.stdout


def test_its_recipe_runs_through_the_entry_point(plugin, tmp_path):
    package, _, env = plugin
    done = subprocess.run([sys.executable, "-m", "tunekit", "run", str(package / "recipes" / "my-cavity.toml"),
                           "train.env_steps=600", "eval.episodes=4", "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["train"]["env_steps"] >= 600 and summary["eval"]["episodes"] == 4
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["plugins"]["tunekit-my-cavity"] == "0.1.0"


def test_a_bad_name_or_a_full_folder_is_refused(tmp_path):
    from tunekit.commands.new_plugin import write_plugin

    with pytest.raises(TunekitError, match="lower-case letters"):
        write_plugin("My_Cavity", tmp_path / "a")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x").write_text("")
    with pytest.raises(TunekitError, match="not empty"):
        write_plugin("ok", tmp_path / "b")


@pytest.mark.parametrize("kind, check", [("agent", "check_agent"), ("reward", "check_reward_term"),
                                         ("observation", "check_observation")])
def test_each_kind_writes_a_package_that_installs_passes_its_contract_and_validates(kind, check, tmp_path):
    package, site = tmp_path / f"tunekit-my-{kind}", tmp_path / "site"
    result = CliRunner().invoke(cli, ["new-plugin", f"my-{kind}", "--kind", kind, "--out", str(package)])
    assert result.exit_code == 0, result.output
    assert "(the package root)" in " ".join(result.output.split())
    module = package / "src" / f"tunekit_my_{kind}"
    assert {p.name for p in module.iterdir()} >= {"__init__.py", "params.py", f"{kind}.py"}
    assert check in (package / "tests" / f"test_my_{kind}.py").read_text()
    done = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                           "--target", str(site), str(package)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    env.pop("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", None)
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(package / "tests")],
                           capture_output=True, text=True, env=env, cwd=package, timeout=300)
    assert tests.returncode == 0 and "2 passed" in tests.stdout, tests.stdout + tests.stderr
    # listed through its entry point without importing torch: the hooks import only params.py
    listed = subprocess.run([sys.executable, "-c", (
        "import sys\nfrom tunekit.cli import cli\n"
        f"try:\n    cli.main(['list', '{kind}', 'my-{kind}'], standalone_mode=False)\nfinally:\n"
        "    print('TORCH', 'torch' in sys.modules)")], capture_output=True, text=True, env=env, timeout=120)
    assert listed.returncode == 0 and f"my-{kind}" in listed.stdout and "TORCH False" in listed.stdout, \
        listed.stdout + listed.stderr
    valid = subprocess.run([sys.executable, "-m", "tunekit", "validate", f"recipes/my-{kind}.toml", "--no-build"],
                           capture_output=True, text=True, env=env, cwd=package, timeout=300)
    assert valid.returncode == 0, valid.stdout + valid.stderr
    if kind == "agent":  # a tuner needs no training: its recipe tests it on held-out units
        run = subprocess.run([sys.executable, "-m", "tunekit", "run", f"recipes/my-{kind}.toml", "eval.episodes=20",
                              "env.num_envs=20", "--out", str(tmp_path / "run")],
                             capture_output=True, text=True, env=env, cwd=package, timeout=300)
        assert run.returncode == 0, run.stdout + run.stderr
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())["eval"]
        assert summary["units"] == "held-out" and summary["success_rate"] >= 0.5


def test_an_unknown_kind_is_refused(tmp_path):
    from tunekit.commands.new_plugin import write_plugin

    with pytest.raises(TunekitError, match="choose one of filter, agent, reward, observation"):
        write_plugin("ok", tmp_path / "a", "policy")
