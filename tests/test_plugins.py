"""Plugins register components through pluggy hooks; a broken plugin is reported, not fatal."""

import importlib.metadata
import types

import pytest

import tests.example_plugin as example_plugin
from tunekit import hookimpl
from tunekit.errors import DuplicateComponentError
from tunekit.plugins import BUILTIN_PLUGINS, Plugins


def test_builtins_register_through_the_same_hooks(fresh_plugins):
    fresh_plugins.registries  # noqa: B018  (the built-in modules are registered when these are built)
    for module in BUILTIN_PLUGINS:
        assert fresh_plugins.pm.get_plugin(module) is not None
    for kind, registry in fresh_plugins.registries.items():
        for component in registry:
            assert component.owner == "tunekit"


def test_a_plugin_registered_in_a_test_then_unregistered(fresh_plugins):
    fresh_plugins.register(example_plugin, name="example")
    assert fresh_plugins.registry("filter").get("toy-filter").owner == "example"
    assert fresh_plugins.registry("reward").names()[-2:] == ["toy-goal", "toy-shaping"]
    fresh_plugins.unregister("example")
    assert "toy-filter" not in fresh_plugins.registry("filter")


def test_a_misspelt_hook_fails_loudly(fresh_plugins):
    module = types.ModuleType("misspelt")

    @hookimpl
    def register_filter_model(register):  # missing the final s
        pass

    module.register_filter_model = register_filter_model
    with pytest.raises(Exception, match="unknown hook"):
        fresh_plugins.register(module, name="misspelt")


def test_duplicate_component_across_plugins_names_both(fresh_plugins):
    other = types.ModuleType("other_vendor")

    @hookimpl
    def register_agents(register):
        register(example_plugin.ToyAgent, "toy-agent")

    other.register_agents = register_agents
    fresh_plugins.register(example_plugin, name="example")
    fresh_plugins.register(other, name="other-vendor")
    with pytest.raises(DuplicateComponentError, match="'example'.*'other-vendor'|'other-vendor'.*'example'"):
        fresh_plugins.registries  # noqa: B018


class _FakeDist:
    def __init__(self, name):
        self.metadata = {"Name": name}
        self.version = "9.9"


class _FakeEntryPoint:
    def __init__(self, name, dist, target):
        self.name, self.dist, self._target = name, _FakeDist(dist), target

    def load(self):
        return self._target()


def test_a_plugin_that_fails_to_import_is_named_and_the_others_still_load(monkeypatch):
    def broken():
        raise ImportError("No module named 'vendor_sdk'")

    points = [
        _FakeEntryPoint("broken", "tunekit-broken", broken),
        _FakeEntryPoint("example", "tunekit-example", lambda: example_plugin),
    ]
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: points if group == "tunekit" else [])
    loaded = Plugins(autoload=True)
    assert [f.distribution for f in loaded.failures] == ["tunekit-broken"]
    assert "vendor_sdk" in loaded.failures[0].message()
    assert loaded.registry("filter").get("toy-filter").owner == "tunekit-example"
    assert "tunekit-broken" in " ".join(loaded.registry("filter").notes)
    versions = loaded.versions()
    assert versions["tunekit-example"] == "9.9" and "tunekit-broken" not in versions


def test_a_hook_that_raises_is_reported_with_its_plugin(fresh_plugins):
    module = types.ModuleType("raising")

    @hookimpl
    def register_reward_terms(register):
        raise RuntimeError("licence server unreachable")

    module.register_reward_terms = register_reward_terms
    fresh_plugins.register(module, name="raising")
    fresh_plugins.registries  # noqa: B018
    assert any("licence server" in f.message() and f.plugin == "raising" for f in fresh_plugins.failures)


def test_autoload_is_switched_off_by_the_environment_variable(monkeypatch):
    called = []
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: called.append(group) or [])
    monkeypatch.setenv("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "1")
    Plugins()
    assert called == []
    monkeypatch.setenv("TUNEKIT_DISABLE_PLUGIN_AUTOLOAD", "")
    Plugins()
    assert called == ["tunekit"]
