"""Contract checks for plugin authors: call one function in your own tests to prove a component fits.

    from tunekit.testing import check_filter_model, check_plugin

    def test_my_filter_fits_tunekit():
        check_filter_model(MyFilter)             # or an instance, or MyFilter with params={...}
                                                 # (check_agent, check_observation, check_reward_term alike)

    def test_my_plugin_registers_cleanly():
        check_plugin(my_plugin_module)

Each check collects every broken rule and raises one ``ContractError`` listing them all, each
saying what tunekit expects; on success it returns what it built, for further assertions.
"""

from __future__ import annotations

import inspect
from typing import Any

import torch

from tunekit.errors import TunekitError

__all__ = ["ContractError", "check_agent", "check_filter_model", "check_observation", "check_plugin", "check_reward_term"]


class ContractError(TunekitError, AssertionError):
    """A component breaks the contract tunekit relies on; lists every problem found."""

    def __init__(self, what: str, problems: list[str]):
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{what} breaks the tunekit contract ({len(self.problems)} problem"
                         f"{'s' if len(self.problems) != 1 else ''}):\n{lines}")


def _describe(obj: Any) -> str:
    cls = obj if inspect.isclass(obj) else type(obj)
    return f"{cls.__module__}.{cls.__qualname__}"


def _params_problems(cls: type) -> list[str]:
    from tunekit.registry import params_model

    try:
        params_model(cls)
    except TunekitError as exc:
        return [f"its constructor cannot be a recipe table: {exc}"]
    return []


def _build(cls: type, params: dict[str, Any] | None, device: str) -> Any:
    from tunekit.registry import params_model

    model = params_model(cls)(**(params or {}))
    kwargs = {k: getattr(model, k) for k in type(model).model_fields}
    if "device" in inspect.signature(cls.__init__).parameters:
        kwargs["device"] = device
    return cls(**kwargs)


def check_filter_model(model, params: dict[str, Any] | None = None, *, device: str = "cpu", num_units: int = 4,
                       seed: int = 0, passive: bool = True, tuned_meets_spec: bool = True,
                       env_steps: int = 3):
    """Check a filter model (class or instance) against the ``tunekit.filters.FilterModel`` contract.

    Checked: it subclasses ``FilterModel``; its constructor is a valid recipe table (typed,
    documented); the attributes have the documented types, shapes, device and dtype; the limits are
    ordered and the sweep ascends and covers the spec's passband; ``units`` is deterministic per
    seed and independent of batch companions; ``measure`` returns ``(n, P)`` complex, finite sweeps,
    the same for a batch as row by row, at random states and at the limits; with ``passive``,
    ``|S11|^2 + |S21|^2 <= 1``; ``tuned_screws`` is None or ``(n, m)`` within the limits and, with
    ``tuned_meets_spec``, meets the spec there; and ``env_steps`` random steps of a ``TuningEnv``
    over the model run (0 to skip).

    Args:
        model: the class (built from ``params`` through its parameter model) or an instance.
        params: recipe parameters when ``model`` is a class.
        device: torch device to build on.
        num_units: batch size of the checks.
        seed: seed of the random screw states.
        passive: require a passive network (off for fitted surrogates, which only approximate).
        tuned_meets_spec: require the spec to hold at ``tuned_screws``.
        env_steps: random env steps to run through ``tunekit.env.TuningEnv``.

    Returns:
        The checked instance.

    Raises:
        ContractError: listing every problem.
    """
    from tunekit.filters.base import FilterModel

    what = f"filter model {_describe(model)}"
    cls = model if inspect.isclass(model) else type(model)
    problems: list[str] = [] if issubclass(cls, FilterModel) else ["it must subclass tunekit.filters.FilterModel"]
    problems += _params_problems(cls)
    if inspect.isclass(model):
        _raise_if(what, problems)
        try:
            model = _build(cls, params, device)
        except Exception as exc:
            raise ContractError(what, [f"building it with params {params or {}} raised {type(exc).__name__}: {exc}"]) from exc
    low, high, freqs, spec = _filter_attributes(model, what, problems)
    _raise_if(what, problems)
    units = _filter_units(model, num_units, what, problems)
    _filter_measure(model, units, low, high, freqs, seed, passive, problems)
    _raise_if(what, problems)
    _filter_tuned_screws(model, units, low, high, spec, tuned_meets_spec, problems)
    _raise_if(what, problems)
    if env_steps:
        try:
            _run_env(model, env_steps, seed)
        except Exception as exc:
            raise ContractError(what, [f"{env_steps} random steps of tunekit.env.TuningEnv over it raised "
                                       f"{type(exc).__name__}: {exc}"]) from exc
    return model


def _raise_if(what: str, problems: list[str]) -> None:
    if problems:
        raise ContractError(what, problems)


def _tolerance(dtype: torch.dtype) -> float:
    return 1e-4 if dtype == torch.float32 else 1e-9


def _filter_attributes(model, what: str, problems: list[str]):
    """``(screw_low, screw_high, frequencies_mhz, spec)`` of ``model``, each problem appended."""
    from tunekit.filters.base import Spec

    fail = problems.append
    m = getattr(model, "num_screws", None)
    if not isinstance(m, int) or isinstance(m, bool) or m < 1:
        fail(f"num_screws must be a positive int, got {m!r}")
        raise ContractError(what, problems)
    dtype, dev = getattr(model, "dtype", None), getattr(model, "device", None)
    if dtype not in (torch.float32, torch.float64):
        fail(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    if not isinstance(dev, torch.device):
        fail(f"device must be a torch.device, got {dev!r}")
    names = getattr(model, "screw_names", None)
    if not isinstance(names, list) or len(names) != m or not all(isinstance(n, str) for n in names):
        fail(f"screw_names must be a list of {m} strings, got {names!r}")
    elif len(set(names)) != m:
        fail(f"screw_names must be unique, got {names}")

    def tensor_attr(name: str, shape: tuple | None) -> torch.Tensor | None:
        value = getattr(model, name, None)
        if not isinstance(value, torch.Tensor):
            fail(f"{name} must be a torch.Tensor, got {type(value).__name__}")
            return None
        if shape is not None and tuple(value.shape) != shape:
            fail(f"{name} must have shape {shape}, got {tuple(value.shape)}")
        if value.dtype != dtype:
            fail(f"{name} must have the model's dtype {dtype}, got {value.dtype}")
        if isinstance(dev, torch.device) and value.device.type != dev.type:
            fail(f"{name} must be on the model's device {dev}, got {value.device}")
        if not bool(torch.isfinite(value).all()):
            fail(f"{name} must be finite")
        return value

    low, high = tensor_attr("screw_low", (m,)), tensor_attr("screw_high", (m,))
    freqs = tensor_attr("frequencies_mhz", None)
    if low is not None and high is not None and low.shape == high.shape and not bool((high > low).all()):
        fail("screw_high must exceed screw_low for every screw")
    if freqs is not None:
        if freqs.ndim != 1 or freqs.numel() < 2:
            fail(f"frequencies_mhz must be (P,) with P >= 2, got {tuple(freqs.shape)}")
        elif not bool((freqs[1:] > freqs[:-1]).all()):
            fail("frequencies_mhz must be strictly ascending")
    spec = getattr(model, "spec", None)
    if not isinstance(spec, Spec):
        fail(f"spec must be a tunekit.filters.Spec, got {type(spec).__name__}")
    elif freqs is not None and freqs.ndim == 1 and freqs.numel() >= 2:
        f1, f2 = spec.passband_mhz
        if f1 < float(freqs[0]) or f2 > float(freqs[-1]):
            fail(f"the spec's passband {spec.passband_mhz} MHz must lie within the sweep "
                 f"{float(freqs[0]):g}-{float(freqs[-1]):g} MHz")
        elif not bool(spec.passband_mask(freqs).any()):
            fail(f"no sweep point lies in the spec's passband {spec.passband_mhz} MHz")
    return low, high, freqs, spec


def _filter_units(model, num_units: int, what: str, problems: list[str]):
    """``units`` of ``num_units`` seeds; deterministic per seed and independent of batch companions."""
    from tensordict import TensorDict

    seeds = torch.arange(num_units, dtype=torch.int64, device=model.device) + 11
    try:
        units = model.units(seeds)
        again = model.units(seeds)
        alone = model.units(seeds[-1:])
    except Exception as exc:
        raise ContractError(what, [f"units(seeds) raised {type(exc).__name__}: {exc}"]) from exc
    if not isinstance(units, TensorDict) or tuple(units.batch_size) != (num_units,):
        problems.append(f"units(seeds) must return a TensorDict with batch size ({num_units},), got "
                        f"{type(units).__name__} {getattr(units, 'batch_size', '')}")
        raise ContractError(what, problems)
    for key in units.keys(include_nested=True, leaves_only=True):
        if not torch.equal(units[key], again[key]):
            problems.append(f"units(seeds) must be deterministic per seed; field {key!r} changed between two calls")
        elif not torch.equal(units[key][-1:], alone[key]):
            problems.append(f"a unit must depend on its seed only; field {key!r} of seed {int(seeds[-1])} differs "
                            "when drawn alone")
    return units


def _sweep_problems(result, label: str, n: int, freqs: torch.Tensor, device: torch.device, passive: bool,
                    tol: float) -> list[str]:
    """What is wrong with one ``measure`` result at ``n`` states."""
    from tunekit.filters.base import Sweep

    if not isinstance(result, Sweep):
        return [f"measure must return a tunekit.filters.Sweep, got {type(result).__name__}"]
    found, p = [], freqs.shape[0]
    if not torch.equal(result.frequencies_mhz, freqs):
        found.append("measure(...).frequencies_mhz must be the model's frequencies_mhz")
    for part in ("s11", "s21", "s22"):
        s = getattr(result, part)
        if s is None:
            if part == "s11":
                found.append("measure must return S11")
        elif tuple(s.shape) != (n, p) or not s.is_complex():
            found.append(f"{part} at {label} must be complex with shape ({n}, {p}), got {s.dtype} {tuple(s.shape)}")
        elif not bool(torch.isfinite(torch.view_as_real(s)).all()):
            found.append(f"{part} at {label} holds NaN or Inf")
        elif s.device.type != device.type:
            found.append(f"{part} must be on the model's device {device}, got {s.device}")
    if passive and result.s11 is not None and result.s11.shape == (n, p):
        power = result.s11.abs() ** 2 + (0 if result.s21 is None else result.s21.abs() ** 2)
        if float(power.max()) > 1 + 1e3 * tol:
            found.append(f"at {label} |S11|^2 + |S21|^2 reaches {float(power.max()):.6g} > 1: a passive filter cannot "
                         "give back more power than it receives (pass passive=False for fitted surrogates)")
    return found


def _filter_measure(model, units, low, high, freqs, seed: int, passive: bool, problems: list[str]) -> None:
    """``measure`` at random states and at the limits: shapes, finiteness, passivity, determinism, rows apart."""
    m, dtype, dev = model.num_screws, model.dtype, model.device
    generator = torch.Generator().manual_seed(seed)
    u = torch.rand(units.shape[0], m, generator=generator, dtype=torch.float64).to(dev)
    screws = (low.double() + u * (high - low).double()).to(dtype)
    corners = torch.stack([low, high, (low + high) / 2, torch.where(torch.arange(m, device=dev) % 2 == 0, low, high)])
    tol = _tolerance(dtype)
    sweep = None
    for label, z, unit_batch in (("random states", screws, units), ("the limits", corners, units[:1].expand(4))):
        try:
            result = model.measure(z, unit_batch)
        except Exception as exc:
            problems.append(f"measure at {label} raised {type(exc).__name__}: {exc}")
            continue
        found = _sweep_problems(result, label, z.shape[0], freqs, dev, passive, tol)
        problems += found
        if label == "random states" and not (found and found[0].startswith("measure must return a tunekit")):
            sweep = result
    if sweep is None or problems:
        return
    again = model.measure(screws, units)
    if not torch.equal(again.s11, sweep.s11):
        problems.append("measure must be deterministic: two calls at the same states differ")
    rows = torch.cat([model.measure(screws[i : i + 1], units[i : i + 1]).s11 for i in range(units.shape[0])])
    if not torch.allclose(rows, sweep.s11, rtol=tol, atol=tol):
        worst = float((rows - sweep.s11).abs().max())
        problems.append(f"measure of a batch must equal measure row by row (differs by {worst:.3g}); rows must not "
                        "interact")


def _filter_tuned_screws(model, units, low, high, spec, tuned_meets_spec: bool, problems: list[str]) -> None:
    """``tuned_screws``: None, or ``(n, m)`` within the limits where (with ``tuned_meets_spec``) the spec holds."""
    from tunekit.filters.base import Spec

    try:
        tuned = model.tuned_screws(units)
    except Exception as exc:
        problems.append(f"tuned_screws raised {type(exc).__name__}: {exc}")
        return
    if tuned is None:
        return
    n, m, tol = units.shape[0], model.num_screws, _tolerance(model.dtype)
    if not isinstance(tuned, torch.Tensor) or tuple(tuned.shape) != (n, m):
        problems.append(f"tuned_screws must return None or a ({n}, {m}) tensor, got {getattr(tuned, 'shape', tuned)!r}")
    elif bool(((tuned < low - tol) | (tuned > high + tol)).any()):
        problems.append("tuned_screws must lie within screw_low..screw_high")
    elif tuned_meets_spec and isinstance(spec, Spec):
        margin = spec.margin_db(model.measure(tuned.to(model.dtype), units))
        if not bool((margin >= 0).all()):
            problems.append(f"at tuned_screws the spec must hold (worst margin {float(margin.min()):.2f} dB): a task "
                            "whose tuned unit fails its spec cannot be solved")


def _run_env(model, steps: int, seed: int) -> None:
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.plugins import registry

    observation = registry("observation").get("s11-db").build({})
    goal = registry("reward").get("goal").build({})
    env = TuningEnv(model, observation, {"goal": (1.0, goal)}, {"num_envs": 2, "max_steps": 2}, seed=seed)
    env.reset()
    generator = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        actions = (2 * torch.rand(2, model.num_screws, generator=generator) - 1).to(model.device, model.dtype)
        _, rewards, _, _ = env.step(actions)
        if tuple(rewards.shape) != (2,) or not bool(torch.isfinite(rewards).all()):
            raise AssertionError(f"the env's rewards came out {rewards!r}")


def check_reward_term(term, params: dict[str, Any] | None = None, *, filter_model=None, num_units: int = 4,
                      seed: int = 0):
    """Check a reward term (class or instance): a valid recipe table, ``(n,)`` finite rewards per transition.

    The transitions are random screw moves of ``filter_model`` (default: the built-in
    ``coupling-matrix`` filter's ``paper-4`` preset).

    Returns:
        The checked instance.
    """
    from tunekit.rewards.base import RewardTerm, Transition

    what = f"reward term {_describe(term)}"
    term, _, _ = _instance(term, params, RewardTerm, "tunekit.rewards.RewardTerm", what)
    problems: list[str] = []
    if filter_model is None:
        from tunekit.plugins import registry

        filter_model = registry("filter").get("coupling-matrix").build({"preset": "paper-4"})
    term.setup(filter_model)
    units = filter_model.units(torch.zeros(num_units, dtype=torch.int64))
    generator = torch.Generator().manual_seed(seed)
    low, high = filter_model.screw_low, filter_model.screw_high
    before = low + torch.rand(num_units, filter_model.num_screws, generator=generator).to(low) * (high - low)
    actions = 2 * torch.rand(num_units, filter_model.num_screws, generator=generator).to(low) - 1
    after = torch.minimum(torch.maximum(before + 0.25 * actions, low), high)
    transition = Transition.from_sweeps(filter_model.measure(before, units), filter_model.measure(after, units),
                                        filter_model.spec, before, after, actions=actions)
    try:
        reward = term(transition)
    except Exception as exc:
        raise ContractError(what, [f"calling it on a transition raised {type(exc).__name__}: {exc}"]) from exc
    if not isinstance(reward, torch.Tensor) or tuple(reward.shape) != (num_units,):
        problems.append(f"it must return a ({num_units},) tensor, got {getattr(reward, 'shape', reward)!r}")
    elif not reward.is_floating_point() or not bool(torch.isfinite(reward).all()):
        problems.append(f"its rewards must be finite floats, got {reward!r}")
    if problems:
        raise ContractError(what, problems)
    return term


def _instance(component, params: dict[str, Any] | None, base: type, public: str, what: str):
    """``(instance, class, given as a class)`` of a component under check: it must subclass ``base``
    (``public``: the name a plugin imports it by) and its constructor must be a recipe table; a class is
    built from ``params``."""
    given_class = inspect.isclass(component)
    cls = component if given_class else type(component)
    problems = [] if issubclass(cls, base) else [f"it must subclass {public}"]
    problems += _params_problems(cls)
    if problems:
        raise ContractError(what, problems)
    return (_build(cls, params, "cpu") if given_class else component), cls, given_class


def _raise(what: str, problems: list[str]):
    raise ContractError(what, problems)


def _paper_4():
    from tunekit.plugins import registry

    return registry("filter").get("coupling-matrix").build({"preset": "paper-4"})


def check_observation(observation, params: dict[str, Any] | None = None, *, filter_model=None, num_units: int = 4,
                      seed: int = 0):
    """Check an observation (class or instance) against the ``tunekit.observations.Observation`` contract.

    Checked: it subclasses ``Observation``; its constructor is a valid recipe table; after ``setup``
    on ``filter_model`` (default: ``coupling-matrix`` ``paper-4``) it has an integer ``dim`` >= 1; on a
    batch of random states it returns ``(n, dim)`` finite floats, each row the same as when that
    state is observed alone (no row reads another); and ``state_dict`` restores into a fresh
    instance that observes the same features without refitting.

    Returns:
        The checked instance.
    """
    from tunekit.observations.base import Observation

    what = f"observation {_describe(observation)}"
    observation, cls, given_class = _instance(observation, params, Observation, "tunekit.observations.Observation", what)
    problems: list[str] = []
    filter_model = filter_model if filter_model is not None else _paper_4()
    generator = torch.Generator(device=filter_model.device).manual_seed(seed)
    units = filter_model.units(torch.arange(max(num_units, 2), dtype=torch.int64))
    try:
        observation.setup(filter_model, units, generator)
    except Exception as exc:
        raise ContractError(what, [f"setup raised {type(exc).__name__}: {exc}"]) from exc
    dim = getattr(observation, "dim", None)
    if not isinstance(dim, int) or isinstance(dim, bool) or dim < 1:
        raise ContractError(what, [f"after setup, dim must be an int >= 1 (the feature length), got {dim!r}"])
    low, high = filter_model.screw_low, filter_model.screw_high
    cpu = torch.Generator().manual_seed(seed)
    screws = low + torch.rand(num_units, filter_model.num_screws, generator=cpu).to(low) * (high - low)
    units = units[:num_units]
    sweep = filter_model.measure(screws, units)
    moves = torch.zeros_like(screws)
    try:
        features = observation(sweep, moves)
    except Exception as exc:
        raise ContractError(what, [f"calling it on a sweep raised {type(exc).__name__}: {exc}"]) from exc
    if not isinstance(features, torch.Tensor) or tuple(features.shape) != (num_units, dim):
        raise ContractError(what, [f"it must return a ({num_units}, dim={dim}) tensor, got "
                                   f"{getattr(features, 'shape', features)!r}"])
    if not features.is_floating_point() or not bool(torch.isfinite(features).all()):
        problems.append("its features must be finite floats")
    alone = observation(filter_model.measure(screws[-1:], units[-1:]), moves[-1:])
    if not torch.allclose(alone[0], features[-1], rtol=1e-4, atol=1e-5):
        problems.append("a state observed alone gives other features than in a batch: a row must not depend on the "
                        "other rows (normalise with statistics fitted in setup, not over the batch)")
    state = observation.state_dict()
    try:
        # an instance's own parameters are unknown here: its fresh twin is built from the class's
        # defaults plus params, so the round trip is checked for a class (or an instance with params)
        fresh = _build(cls, params, "cpu") if given_class or params is not None else None
        if fresh is None:
            return observation if not problems else _raise(what, problems)
        fresh.load_state_dict(state)
        fresh.setup(filter_model, units, torch.Generator(device=filter_model.device).manual_seed(seed + 1))
        again = fresh(sweep, moves)
        if not torch.allclose(again, features, rtol=1e-4, atol=1e-5):
            problems.append("a fresh instance given state_dict() (and set up with another seed) observes other "
                            "features: state_dict must hold what setup fitted")
    except Exception as exc:
        problems.append(f"restoring state_dict() into a fresh instance raised {type(exc).__name__}: {exc}")
    if problems:
        raise ContractError(what, problems)
    return observation


def check_agent(agent, params: dict[str, Any] | None = None, *, filter_model=None, num_envs: int = 4, steps: int = 12,
                seed: int = 0):
    """Check an agent (class or instance) against the ``tunekit.agents.Agent`` contract, on a real env.

    Checked: it subclasses ``Agent``; its constructor is a valid recipe table; set up on a
    ``TuningEnv`` over ``filter_model`` (default: ``coupling-matrix`` ``paper-4``, the ``s11-db``
    observation, the ``goal`` reward) it returns ``(num_envs, m)`` finite actions within the env's
    action bounds for ``steps`` steps, with and without exploration; ``reset`` of some envs and
    ``observe`` (for an agent that learns step by step) run; and ``state_dict`` restores into a fresh
    instance that acts the same on the same observations.

    Returns:
        The checked instance (after the steps).
    """
    from tunekit.agents.base import Agent
    from tunekit.env.build import env_info_of
    from tunekit.env.tuning_env import TuningEnv
    from tunekit.plugins import registry

    what = f"agent {_describe(agent)}"
    agent, cls, given_class = _instance(agent, params, Agent, "tunekit.agents.Agent", what)
    problems: list[str] = []
    filter_model = filter_model if filter_model is not None else _paper_4()
    observation = registry("observation").get("s11-db").build({})
    goal = registry("reward").get("goal").build({})
    env = TuningEnv(filter_model, observation, {"goal": (1.0, goal)}, {"num_envs": num_envs, "max_steps": 4}, seed=seed)
    info = env_info_of(env)
    step_by_step = agent.learns and not hasattr(agent, "train_with")
    try:
        agent.setup(info, seed)
        observations, _ = env.reset()
        for step in range(steps):
            actions = agent.act(observations, explore=step % 2 == 0)
            if not isinstance(actions, torch.Tensor) or tuple(actions.shape) != (num_envs, info.num_screws):
                raise ContractError(what, [f"act must return a ({num_envs}, {info.num_screws}) tensor, got "
                                           f"{getattr(actions, 'shape', actions)!r}"])
            if not bool(torch.isfinite(actions).all()):
                raise ContractError(what, [f"act returned non-finite actions at step {step}: {actions!r}"])
            if bool((actions < info.action_low - 1e-6).any() or (actions > info.action_high + 1e-6).any()):
                raise ContractError(what, [f"act returned actions outside [action_low, action_high] = [-1, 1] at step "
                                           f"{step}: {actions!r}"])
            next_observations, rewards, dones, extras = env.step(actions)
            if step_by_step:
                final = extras.get("final_observation", next_observations)
                agent.observe(observations, actions, rewards, final, extras["terminated"], dones)
            if bool(dones.any()):
                agent.reset(dones.nonzero().squeeze(1))
            observations = next_observations
    except ContractError:
        raise
    except Exception as exc:
        raise ContractError(what, [f"stepping it on a TuningEnv raised {type(exc).__name__}: {exc}"]) from exc
    state = agent.state_dict()
    if not isinstance(state, dict):
        raise ContractError(what, [f"state_dict must return a dict, got {type(state).__name__}"])
    if not given_class and params is None:  # an instance's own parameters are unknown: no twin to compare
        return agent
    fresh = _build(cls, params, "cpu")
    try:
        fresh.setup(info, seed)
        fresh.load_state_dict(state)
        if agent.learns:
            ids = torch.arange(num_envs)
            agent.reset(ids)
            fresh.reset(ids)
            if not torch.allclose(agent.act(observations), fresh.act(observations), atol=1e-6):
                problems.append("a fresh instance given state_dict() acts otherwise on the same observations: "
                                "state_dict must hold the policy")
    except Exception as exc:
        problems.append(f"restoring state_dict() into a fresh instance raised {type(exc).__name__}: {exc}")
    if problems:
        raise ContractError(what, problems)
    return agent


def check_plugin(plugin, name: str = "plugin-under-test", *, build_filters: bool = True) -> dict[str, list[str]]:
    """Register ``plugin`` (a module or object with hook implementations) beside the built-ins and check it.

    Checked: pluggy accepts its hooks (no misspelt hook name); its components register without
    clashing with the built-ins; every component's constructor is a valid recipe table; with
    ``build_filters``, every filter model whose parameters all have defaults builds and passes
    ``check_filter_model``.

    Returns:
        ``{kind: [component names]}`` it registered.
    """
    from tunekit.plugins import Plugins

    plugins = Plugins(autoload=False)
    try:
        plugins.register(plugin, name=name)
        registries = plugins.registries
    except Exception as exc:
        raise ContractError(f"plugin {name!r}", [f"registering it raised {type(exc).__name__}: {exc}"]) from exc
    problems = [f.message() for f in plugins.failures if f.plugin == name]
    found: dict[str, list[str]] = {}
    for kind, registry in registries.items():
        for component in registry:
            if component.owner != name:
                continue
            found.setdefault(kind, []).append(component.name)
            if kind == "filter" and build_filters and not any(f.is_required() for f in component.params.model_fields.values()):
                try:
                    check_filter_model(component.cls)
                except ContractError as exc:
                    problems += [f"filter {component.name!r}: {p}" for p in exc.problems]
    if not found:
        problems.append("it registered no component: implement a register_* hook (tunekit.hookspecs) and call "
                        "register(cls, name) in it")
    if problems:
        raise ContractError(f"plugin {name!r}", problems)
    return found
