import os

# Tests see only the built-in plugins plus the ones they register themselves.
os.environ.setdefault("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Every test runs torch on one thread: its small batches run many times faster so on a shared
    2-core machine (a module-scoped fixture that trains uses ``tests.data.helpers.one_thread``)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture
def fresh_plugins():
    """A freshly loaded plugin set, installed as the process-wide one for the test's duration."""
    from tunekit import plugins

    plugins.reset_plugins()
    loaded = plugins.get_plugins()
    yield loaded
    plugins.reset_plugins()


@pytest.fixture
def toy_plugins(fresh_plugins):
    """The built-ins plus the toy components of ``tests/example_plugin.py``."""
    import tests.example_plugin as example_plugin

    fresh_plugins.register(example_plugin, name="example")
    return fresh_plugins


@pytest.fixture
def write(tmp_path):
    """``write("name.toml", text)`` -> path of a file in a temporary folder."""

    def _write(name: str, text: str):
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return _write
