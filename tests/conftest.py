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


class SmallDisk:
    """A small file system of its own (``path``), which a test can fill to the last few bytes."""

    def __init__(self, path):
        self.path = path
        self.filler = path / ".filler"

    def free(self) -> int:
        import shutil

        return shutil.disk_usage(self.path).free

    def fill(self, leave: int = 0) -> None:
        """Write a filler file until at most ``leave`` bytes are free (the disk is full for ``leave=0``)."""
        with open(self.filler, "ab", buffering=0) as handle:
            block = bytes(4096)
            try:
                while self.free() > leave:
                    handle.write(block if self.free() - leave >= 4096 else bytes(self.free() - leave))
            except OSError:  # ENOSPC: as full as it gets
                pass

    def release(self) -> None:
        self.filler.unlink(missing_ok=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs mounted at ``tmp_path/disk`` for real disk-full tests; skipped where this process may
    not mount one (not root, or a container without the capability): the injected variants run there."""
    import subprocess

    path = tmp_path / "disk"
    path.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(path)],
                                 capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"cannot mount a small file system here: {exc}")
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small file system here: {mounted.stderr.decode(errors='replace').strip()}")
    try:
        yield SmallDisk(path)
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)
