"""Loading plugins and building the component registries from them.

Built-in components register through exactly the hooks a third-party plugin implements: the modules
in ``BUILTIN_PLUGINS`` are registered with the plugin manager like any entry point of group
``tunekit``. Set ``TUNEKIT_DISABLE_PLUGIN_AUTOLOAD=1`` to load only the built-ins (tests do).

The built-in modules are registered when the registries are first built, not when ``Plugins`` is
made: listing and adding plugin commands (``tunekit --help``) imports only the third-party plugin
modules, which should therefore import their heavy modules inside the hooks. The built-ins register
their classes by ``"module:Class"`` path with torch-free parameter models (``tunekit.registry``), so
building the registries imports no torch either: ``tunekit list``, ``plugins``, ``schema`` and
``validate --no-build`` answer without it.

A plugin that fails to import, or whose hook raises, is recorded in ``failures`` with its
distribution name; the other plugins load as usual.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import traceback
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING

import pluggy

from tunekit import hookspecs
from tunekit.errors import PluginError, TunekitError

if TYPE_CHECKING:  # the registry imports pydantic: loaded with the registries, not for `tunekit --help`
    from tunekit.registry import Registry

ENTRY_POINT_GROUP = "tunekit"
DISABLE_AUTOLOAD_ENV = "TUNEKIT_DISABLE_PLUGIN_AUTOLOAD"

BUILTIN_PLUGINS = (
    "tunekit.filters",
    "tunekit.observations",
    "tunekit.rewards",
    "tunekit.agents",
    "tunekit.hardware",
    "tunekit.data",
    "tunekit.transfer",
)

# hook name -> registry kind
HOOKS = {
    "register_filter_models": "filter",
    "register_observations": "observation",
    "register_reward_terms": "reward",
    "register_agents": "agent",
    "register_transfer_strategies": "transfer",
    "register_hardware_backends": "hardware",
}


@dataclass
class PluginFailure:
    plugin: str
    distribution: str | None
    error: str
    where: str  # "import" or a hook name

    def message(self) -> str:
        dist = f" (distribution {self.distribution!r})" if self.distribution else ""
        stage = "failed to import" if self.where == "import" else f"raised in {self.where}"
        return f"plugin {self.plugin!r}{dist} {stage}: {self.error}; its components are not available"


@dataclass
class PluginInfo:
    name: str
    distribution: str | None
    version: str | None
    builtin: bool
    components: dict[str, list[str]] = field(default_factory=dict)


class Plugins:
    """A plugin manager plus the registries it produced."""

    def __init__(self, autoload: bool | None = None):
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self.failures: list[PluginFailure] = []
        self.distributions: dict[str, tuple[str, str]] = {}  # plugin name -> (dist, version)
        self._builtins_loaded = False
        if autoload is None:
            autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "") in ("", "0", "false")
        if autoload:
            self._load_entry_points()
        self.pm.check_pending()
        self._registries: dict[str, Registry] | None = None

    def _load_entry_points(self) -> None:
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            dist = getattr(ep, "dist", None)
            dist_name = dist.metadata["Name"] if dist is not None else None
            version = dist.version if dist is not None else None
            if self.pm.get_plugin(ep.name) is not None:
                continue
            try:
                plugin = ep.load()
            except Exception as exc:  # a broken plugin must not take the others down
                self.failures.append(PluginFailure(ep.name, dist_name, _describe(exc), "import"))
                continue
            try:
                self.pm.register(plugin, name=ep.name)
            except Exception as exc:
                self.failures.append(PluginFailure(ep.name, dist_name, _describe(exc), "register"))
                continue
            self.distributions[ep.name] = (dist_name or ep.name, version or "?")

    def _load_builtins(self) -> None:
        """Register the built-in modules (first, so that they own their names in duplicate errors)."""
        if self._builtins_loaded:
            return
        self._builtins_loaded = True
        for module_name in BUILTIN_PLUGINS:
            self.pm.register(importlib.import_module(module_name), name=module_name)
        self.pm.check_pending()

    def _hookimpls(self, hook_name: str) -> list:
        """The hook's implementations in registration order, the built-ins first."""
        impls = list(reversed(getattr(self.pm.hook, hook_name).get_hookimpls()))
        return sorted(impls, key=lambda impl: impl.plugin_name not in BUILTIN_PLUGINS)

    # -- plugins added by hand (tests, notebooks) ---------------------------------------------
    def register(self, plugin, name: str | None = None) -> str:
        registered = self.pm.register(plugin, name=name)
        self.pm.check_pending()
        self._registries = None
        return registered

    def unregister(self, name: str) -> None:
        self.pm.unregister(name=name)
        self._registries = None

    def owner(self, plugin_name: str) -> str:
        if plugin_name.startswith("tunekit."):
            return "tunekit"
        return self.distributions.get(plugin_name, (plugin_name, ""))[0]

    # -- registries -----------------------------------------------------------------------------
    @property
    def registries(self) -> dict[str, Registry]:
        if self._registries is None:
            self._registries = self._build_registries()
        return self._registries

    def registry(self, kind: str) -> Registry:
        from tunekit.registry import KINDS

        if kind not in KINDS:
            raise TunekitError(f"unknown component kind {kind!r}; kinds are: {', '.join(KINDS)}")
        return self.registries[kind]

    def _build_registries(self) -> dict[str, Registry]:
        from tunekit.registry import KINDS, Registry

        self._load_builtins()
        self.failures = [f for f in self.failures if f.where in ("import", "register")]
        registries = {kind: Registry(kind) for kind in KINDS}
        for hook_name, kind in HOOKS.items():
            registry = registries[kind]
            for impl in self._hookimpls(hook_name):
                owner = self.owner(impl.plugin_name)
                register = partial(_register_into, registry, owner)
                try:
                    impl.function(**{arg: register for arg in impl.argnames})
                except TunekitError:
                    raise
                except Exception as exc:
                    dist = self.distributions.get(impl.plugin_name, (None,))[0]
                    self.failures.append(PluginFailure(impl.plugin_name, dist, _describe(exc), hook_name))
        notes = [f.message() for f in self.failures]
        for registry in registries.values():
            registry.notes = notes
        return registries

    def add_commands(self, cli) -> None:
        """Let the plugins add their commands to ``cli`` (built-in commands live in ``tunekit.cli``)."""
        for impl in self._hookimpls("register_commands"):
            try:
                impl.function(**{arg: cli for arg in impl.argnames})
            except Exception as exc:
                dist = self.distributions.get(impl.plugin_name, (None,))[0]
                self.failures.append(PluginFailure(impl.plugin_name, dist, _describe(exc), "register_commands"))

    def info(self) -> list[PluginInfo]:
        """Every loaded plugin, its distribution, version and components."""
        import tunekit

        self.registries  # noqa: B018  (builds them, recording hook failures)
        by_owner: dict[str, dict[str, list[str]]] = {}
        for kind, registry in self.registries.items():
            for component in registry:
                by_owner.setdefault(component.owner, {}).setdefault(kind, []).append(component.name)
        infos = [PluginInfo("tunekit", "tunekit", tunekit.__version__, True, by_owner.pop("tunekit", {}))]
        for plugin_name, (dist, version) in sorted(self.distributions.items()):
            infos.append(PluginInfo(plugin_name, dist, version, False, by_owner.pop(dist, {})))
        for owner, components in sorted(by_owner.items()):  # registered by hand
            infos.append(PluginInfo(owner, None, None, False, components))
        return infos

    def versions(self) -> dict[str, str]:
        import tunekit

        out = {"tunekit": tunekit.__version__}
        out.update({dist: version for dist, version in self.distributions.values()})
        return out


def _register_into(registry: Registry, owner: str, cls, name: str | None = None, *, params=None) -> None:
    """``register(cls, name)``; ``register("module:Class", name, params=Model)`` imports the class when it is built."""
    if name is None:
        name = getattr(cls, "name", None) if not isinstance(cls, str) else None
        if not isinstance(name, str):
            raise PluginError(f"plugin {owner!r}: register({cls!r}) needs a name: register(cls, 'my-name')")
    registry.add(cls, name, owner, params=params)


def _describe(exc: BaseException) -> str:
    last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    where = f" (at {last[0].filename}:{last[0].lineno})" if last else ""
    return f"{type(exc).__name__}: {exc}{where}"


_plugins: Plugins | None = None


def get_plugins() -> Plugins:
    """The process-wide plugins, loaded on first use."""
    global _plugins
    if _plugins is None:
        _plugins = Plugins()
    return _plugins


def reset_plugins() -> None:
    """Forget the loaded plugins (the next ``get_plugins()`` loads them anew)."""
    global _plugins
    _plugins = None


def registry(kind: str) -> Registry:
    """The registry of one component kind: ``registry("filter").get("coupling-matrix")``."""
    return get_plugins().registry(kind)
