"""The package imports downward only, and no package uses another's private names.

The layers are ``LAYERS`` in ``benchmarks/code_metrics.py`` (bottom first: the core, the components,
env, agents, transfer, runs, experiment, procedures, view, commands); every module under ``tunekit/``
is read with ``ast``, imports inside functions included, and no two packages import each other.
"""

from pathlib import Path

import pytest

from benchmarks.code_metrics import LAYERS, imports_of, layer_of, measure

ROOT = Path(__file__).resolve().parents[1]


def describe(found) -> str:
    return "\n".join(f"  {i.where} imports {i.target} ({LAYERS[layer_of(i.module)][0]} -> "
                     f"{LAYERS[layer_of(i.target)][0]})" for i in found)


def test_every_module_belongs_to_a_layer():
    for path in (ROOT / "tunekit").rglob("*.py"):
        for imported in imports_of(ROOT, path):
            layer_of(imported.module), layer_of(imported.target)  # KeyError names a module no layer holds


def test_no_import_points_up_a_layer():
    upward = measure(ROOT).upward
    assert not upward, ("imports from a lower layer of a higher one (move the shared piece down, or the importer "
                        "up):\n" + describe(upward))


def test_no_two_packages_import_each_other():
    two_way = measure(ROOT).two_way
    assert not two_way, ("packages that import each other (one of them must not know the other):\n"
                         + "\n".join(f"  {a} <-> {b}" for a, b in two_way))


def test_no_package_imports_another_packages_private_names():
    private = measure(ROOT).private
    assert not private, ("private names imported across packages (make them public where both can import them):\n"
                         + "\n".join(f"  {i.where} imports {i.target}.{name}" for i, name in private))


@pytest.mark.parametrize("source, upward", [
    ("from tunekit.experiment.training import train\n", True),  # env -> experiment
    ("def f():\n    from tunekit.cli import console\n", True),  # inside a function still counts
    ("from tunekit.settings import EnvSettings\n", False),  # env -> core
    ("from ..experiment import runner\n", True),  # relative
])
def test_an_upward_import_in_env_is_caught(tmp_path, source, upward):
    package = tmp_path / "tunekit" / "env"
    package.mkdir(parents=True)
    (tmp_path / "tunekit" / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    (package / "probe.py").write_text(source)
    for name in ("experiment", "cli.py", "settings.py"):
        target = tmp_path / "tunekit" / name
        target.mkdir() if "." not in name else target.write_text("")
    (tmp_path / "tunekit" / "experiment" / "__init__.py").write_text("")
    found = [i for i in imports_of(tmp_path, package / "probe.py") if layer_of(i.target) > layer_of(i.module)]
    assert bool(found) == upward, found


def test_a_private_import_across_packages_is_caught(tmp_path):
    (tmp_path / "tunekit" / "transfer").mkdir(parents=True)
    (tmp_path / "tunekit" / "transfer" / "probe.py").write_text(
        "from tunekit.runs.checkpoint import _parameters_set, load_checkpoint\n")
    (tmp_path / "tunekit" / "transfer" / "same.py").write_text("from tunekit.transfer.inverse import _private\n")
    found = measure(tmp_path).private
    assert [(i.module, name) for i, name in found] == [("tunekit.transfer.probe", "_parameters_set")]
