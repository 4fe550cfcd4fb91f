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
