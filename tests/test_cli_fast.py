"""Help and shell completion answer without importing torch; commands load what they use."""

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from tunekit import hookimpl
from tunekit.cli import BUILTIN_COMMANDS, cli

ROOT = Path(__file__).resolve().parents[1]


def modules_after(*argv: str, env: dict | None = None) -> dict:
    """Run ``tunekit ARGV`` in a fresh interpreter; the exit code and whether torch was imported."""
    code = (
        "import json, sys\n"
        "from tunekit.cli import main\n"
        f"code = main({list(argv)!r})\n"
        "print(json.dumps({'code': code, 'torch': 'torch' in sys.modules, 'plugins': 'tunekit.filters' in sys.modules,\n"
        "                  'pydantic': 'pydantic' in sys.modules}))\n"
    )
    environment = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environment, cwd=ROOT,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_help_imports_neither_torch_nor_the_builtin_plugins():
    assert modules_after("--help") == {"code": 0, "torch": False, "plugins": False, "pydantic": False}


@pytest.mark.parametrize("argv", [("tune", "show", "--help"), ("dataset", "sample", "--help"), ("run", "--help")])
def test_command_help_does_not_import_torch(argv):
    assert modules_after(*argv)["torch"] is False


def test_shell_completion_does_not_import_torch():
    env = {"_TUNEKIT_COMPLETE": "bash_complete", "COMP_WORDS": "tunekit da", "COMP_CWORD": "1"}
    code = ("import sys\nfrom tunekit.cli import cli\n"
            "try:\n    cli.main(prog_name='tunekit', complete_var='_TUNEKIT_COMPLETE')\n"
            "except SystemExit:\n    pass\nprint('torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT), **env})
    assert out.stdout.split() == ["plain,dataset", "False"]


def test_every_builtin_command_module_imports_without_torch():
    code = ("import importlib, sys\n"
            f"for target in {sorted(BUILTIN_COMMANDS.values())!r}:\n"
            "    module, attribute = target.split(':')\n"
            "    getattr(importlib.import_module(module), attribute)\n"
            "print('torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == "False", out.stderr


def test_every_builtin_command_is_listed_and_resolves():
    ctx = click.Context(cli)
    names = cli.list_commands(ctx)
    assert set(BUILTIN_COMMANDS) <= set(names)
    for name in BUILTIN_COMMANDS:
        assert isinstance(cli.get_command(ctx, name), click.Command)


def test_tune_show_prints_its_own_help():
    result = CliRunner().invoke(cli, ["tune", "show", "--help"], prog_name="tunekit")
    assert result.exit_code == 0
    assert "Usage: tunekit tune show [OPTIONS] STUDY" in result.output
    assert "--trials" not in result.output


def test_a_plugin_command_is_listed_and_runs(fresh_plugins, monkeypatch):
    plugin = types.ModuleType("greeting_plugin")

    @hookimpl
    def register_commands(cli):
        @cli.command(name="greet")
        @click.argument("who")
        def greet(who):
            """Say hello to WHO."""
            click.echo(f"hello {who}")

    plugin.register_commands = register_commands
    fresh_plugins.register(plugin, name="greeting")
    monkeypatch.setattr(cli, "commands", dict(cli.commands))  # the plugin's command is added to a copy
    monkeypatch.setattr(cli, "_plugin_commands_added", False)
    listing = CliRunner().invoke(cli, ["--help"])
    assert "greet" in listing.output and "Say hello to WHO." in listing.output
    assert CliRunner().invoke(cli, ["greet", "filters"]).output == "hello filters\n"


@pytest.mark.parametrize("argv", [("list", "agent"), ("plugins",), ("plugins", "--json")])
def test_listing_agents_and_plugins_does_not_import_torch(argv):
    # the built-ins register by "module:Class" path with torch-free parameter models (tunekit.agents.params)
    assert modules_after(*argv) == {"code": 0, "torch": False, "plugins": True, "pydantic": True}


def test_building_a_lazily_registered_component_imports_its_class():
    code = ("import sys\nfrom tunekit.plugins import get_plugins\n"
            "td3 = get_plugins().registry('agent').get('td3')\n"
            "before = td3.loaded, 'torch' in sys.modules\n"
            "agent = td3.build({'hidden_dims': [8]})\n"
            "print(before, td3.loaded, 'torch' in sys.modules, type(agent).__name__, agent.hidden_dims)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.split("\n")[0] == "(False, False) True True TD3 [8]", out.stderr


def test_validate_without_building_still_reports_every_table_problem(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text('[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n[agent]\nkind = "td3"\nactor_learnig_rate = 1e-3\n')
    result = CliRunner().invoke(cli, ["validate", str(recipe), "--no-build"])
    assert result.exit_code == 2 and "agent.actor_learnig_rate" in result.output
    assert "did you mean 'actor_learning_rate'" in result.output
    recipe.write_text('[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n[agent]\nkind = "td3"\n')
    result = CliRunner().invoke(cli, ["validate", str(recipe), "--no-build"])
    assert result.exit_code == 0 and "components not built (--no-build)" in result.output
