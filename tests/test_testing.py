"""tunekit.testing: the contract checks pass the built-ins and name what a broken component gets wrong."""

import types

import pytest
import torch
from tensordict import TensorDict

from tests.example_plugin import ToyFilter
from tunekit import hookimpl
from tunekit.filters.base import FilterModel, Spec, Sweep
from tunekit.testing import ContractError, check_filter_model, check_plugin, check_reward_term


class Resonator(FilterModel):
    """One lossless resonator: a correct little filter model that the tests break one rule at a time.

    Args:
        flaw: which rule to break (none: a correct model).
    """

    def __init__(self, flaw: str = "none", device: str = "cpu"):
        self.flaw = flaw
        self.device, self.dtype = torch.device(device), torch.float64
        self.num_screws, self.screw_names = 1, ["R1"]
        self.screw_low = torch.tensor([-3.0], dtype=torch.float64)
        self.screw_high = torch.tensor([3.0], dtype=torch.float64)
        self.frequencies_mhz = torch.linspace(-3.0, 3.0, 61, dtype=torch.float64) + 100.0
        self.spec = Spec((99.9, 100.1), 3.0)

    def units(self, seeds):
        seeds = torch.as_tensor(seeds, dtype=torch.int64).reshape(-1)
        offset = torch.rand(seeds.shape[0], dtype=torch.float64) if self.flaw == "random-units" else 0.1 * (seeds % 5)
        return TensorDict({"offset": offset}, batch_size=[seeds.shape[0]])

    def measure(self, screws, units):
        lam = (self.frequencies_mhz - 100.0)[None, :] + screws - units["offset"][:, None]
        if self.flaw == "batch-mixing":
            lam = lam + screws.mean()
        s21 = 1 / (1 + 1j * lam)
        s11 = -1j * lam * s21
        if self.flaw == "gain":
            s11 = 2 * s11
        if self.flaw == "wrong-shape":
            s11 = s11[:, :-1]
        return Sweep(self.frequencies_mhz, s11, s21)

    def tuned_screws(self, units):
        tuned = units["offset"][:, None].clone()
        return tuned + 2.0 if self.flaw == "detuned" else tuned


def test_a_correct_model_and_the_builtin_coupling_matrix_pass():
    check_filter_model(Resonator)
    check_filter_model(Resonator())
    check_filter_model(__import__("tunekit.filters", fromlist=["CouplingMatrixFilter"]).CouplingMatrixFilter,
                       {"preset": "easy-2"})


@pytest.mark.parametrize("flaw, message", [
    ("random-units", r"units\(seeds\) must be deterministic per seed"),
    ("batch-mixing", "measure of a batch must equal measure row by row"),
    ("gain", "a passive filter cannot give back more power"),
    ("wrong-shape", r"s11 at random states must be complex with shape \(4, 61\)"),
    ("detuned", "at tuned_screws the spec must hold"),
])
def test_each_broken_rule_is_named(flaw, message):
    with pytest.raises(ContractError, match=message):
        check_filter_model(Resonator, {"flaw": flaw})


def test_a_class_that_is_not_a_filter_model():
    with pytest.raises(ContractError, match="must subclass tunekit.filters.FilterModel"):
        check_filter_model(ToyFilter)


def test_check_plugin_reports_what_it_registered():
    plugin = types.ModuleType("resonator_plugin")

    @hookimpl
    def register_filter_models(register):
        register(Resonator, "resonator")

    plugin.register_filter_models = register_filter_models
    assert check_plugin(plugin) == {"filter": ["resonator"]}
    with pytest.raises(ContractError, match="registered no component"):
        check_plugin(types.ModuleType("empty"))


def test_builtin_reward_terms_pass():
    from tunekit.plugins import registry

    for name in ("goal", "limit", "return-loss-shaping"):
        check_reward_term(registry("reward").get(name).cls)


# -- observations and agents ---------------------------------------------------------------------

from tunekit.agents.base import Agent  # noqa: E402
from tunekit.observations.base import Observation  # noqa: E402
from tunekit.plugins import registry  # noqa: E402
from tunekit.testing import check_agent, check_observation  # noqa: E402


@pytest.mark.parametrize("name", ["s11-db", "pca", "s11-time", "coupling-deviation"])
def test_builtin_observations_pass(name):
    observation = check_observation(registry("observation").get(name).cls)
    assert observation.dim >= 1


class Peak(Observation):
    """The in-band |S11| peak, dB; ``flaw`` breaks one rule."""

    def __init__(self, flaw: str = "none"):
        self.flaw = flaw

    def setup(self, filter_model, units, generator):
        self.dim = 1 if self.flaw != "no-dim" else 0
        self.offset = float(torch.rand(1, generator=generator, device=filter_model.device)) if self.flaw == "unsaved-fit" else 0.0

    def __call__(self, sweep, screw_moves):
        peak = sweep.s11_db().amax(dim=1, keepdim=True) + self.offset
        if self.flaw == "batch-norm":
            peak = peak - peak.mean()
        if self.flaw == "wrong-shape":
            return peak[:, 0]
        return peak


def test_a_correct_observation_passes():
    check_observation(Peak)


@pytest.mark.parametrize("flaw, message", [
    ("batch-norm", "a row must not depend on the other rows"),
    ("wrong-shape", "it must return a (4, dim=1) tensor"),
    ("no-dim", "dim must be an int >= 1"),
    ("unsaved-fit", "state_dict must hold what setup fitted"),
])
def test_each_broken_observation_rule_is_named(flaw, message):
    with pytest.raises(ContractError, match=message.replace("(", r"\(").replace(")", r"\)")):
        check_observation(Peak, {"flaw": flaw})


@pytest.mark.parametrize("name, params", [("td3", {"batch_size": 8, "learning_starts": 8}), ("dqn", {"batch_size": 8}),
                                          ("coordinate-search", None), ("model-tuner", None),
                                          ("dagger", {"batch_size": 8, "learning_starts": 8})])
def test_builtin_agents_pass(name, params):
    check_agent(registry("agent").get(name).cls, params)


class Nudge(Agent):
    """Turns every screw by a learnt constant; ``flaw`` breaks one rule."""

    def __init__(self, flaw: str = "none", device: str = "cpu"):
        self.flaw = flaw

    def setup(self, env_info, seed):
        super().setup(env_info, seed)
        self.bias = torch.full((env_info.num_screws,), 0.1 * (seed + 1))

    def act(self, observations, explore=False):
        n = observations["policy"].shape[0]
        if self.flaw == "too-far":
            return torch.full((n, self.env_info.num_screws), 2.0)
        if self.flaw == "one-screw-short":
            return self.bias[None, :-1].expand(n, -1)
        return self.bias[None].expand(n, -1).clone()

    def observe(self, observations, actions, rewards, next_observations, terminated, dones):
        self.bias = (self.bias + 0.01 * rewards.mean()).clamp(-1, 1)
        return {}

    def state_dict(self):
        return {} if self.flaw == "forgets" else {"bias": self.bias.clone()}

    def load_state_dict(self, state):
        if state:
            self.bias = state["bias"].clone()


def test_a_correct_agent_passes():
    check_agent(Nudge)


@pytest.mark.parametrize("flaw, message", [
    ("too-far", "outside \\[action_low, action_high\\]"),
    ("one-screw-short", "act must return a \\(4, 4\\) tensor"),
    ("forgets", "state_dict must hold the policy"),
])
def test_each_broken_agent_rule_is_named(flaw, message):
    with pytest.raises(ContractError, match=message):
        check_agent(Nudge, {"flaw": flaw})
