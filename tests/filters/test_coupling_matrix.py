"""CouplingMatrixFilter: presets, the FilterModel contract, and bad input named by parameter."""

import math
import re

import pytest
import torch

from tunekit.errors import TunekitError
from tunekit.filters import CouplingMatrixFilter, Sweep
from tunekit.filters.coupling_matrix import FilterParameterError, NonFiniteResponseError
from tunekit.filters.presets import GENERIC, OPTION_VALUES, PRESETS
from tunekit.filters.response import response
from tunekit.filters.synthesis import chebyshev_chain_matrix
from tunekit.registry import params_model


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_builds_and_its_tuned_units_pass_while_random_starts_fail(preset):
    model = CouplingMatrixFilter(preset=preset)
    assert model.num_screws == len(model.screw_names) == model.screw_low.shape[0]
    units = model.units(torch.arange(32))
    assert units.batch_size == torch.Size([32])
    tuned = model.tuned_screws(units)
    sweep = model.measure(tuned, units)
    assert isinstance(sweep, Sweep) and sweep.s11.shape == (32, model.frequencies_mhz.shape[0])
    assert sweep.s11.dtype == torch.complex64
    assert model.spec.passes(sweep).all()
    starts = model.sample_screws(256, torch.Generator().manual_seed(0))
    assert ((starts >= model.screw_low) & (starts <= model.screw_high)).all()
    passing = model.spec.passes(model.measure(starts, units[torch.arange(256) % 32])).float().mean()
    assert passing < (0.2 if preset == "easy-2" else 0.02)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_is_far_out_of_tune_with_all_screws_at_one_end_of_their_travel(preset):
    model = CouplingMatrixFilter(preset=preset, dtype="float64")
    nominal = CouplingMatrixFilter(preset=preset, dtype="float64", offset_spread=0, sensitivity_spread=0, coupling_error=0)
    unit = nominal.units([0])
    for corner, reported in zip((model.screw_low, model.screw_high), model.corner_return_loss_db()):
        measured = float(nominal.spec.worst_return_loss_db(nominal.measure(corner[None], unit))[0])
        assert measured == pytest.approx(reported, abs=1e-9) and measured <= 3.0
        # ... and so is every one of 200 manufactured units, not only the nominal one
        units = model.units(torch.arange(200))
        corner_rl = model.spec.worst_return_loss_db(model.measure(corner.expand(200, -1), units))
        assert corner_rl.max() <= 3.0
        # a screw set pushed to one end is worse than a typical random start, never a near-tuned trap
        starts = model.sample_screws(200, torch.Generator().manual_seed(1))
        start_rl = model.spec.worst_return_loss_db(model.measure(starts, units))
        assert corner_rl.median() < start_rl.median()


SCREW_OPTIONS = [{"coupling_screws": True}, {"coupling_screws": False}, {"port_coupling_screws": True},
                 {"coupling_screws": True, "port_coupling_screws": True}]


@pytest.mark.parametrize("options", SCREW_OPTIONS, ids=lambda o: "+".join(k for k, v in o.items() if v) or "resonators")
@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_builds_with_coupling_and_port_screws_on_or_off_and_stays_a_fair_task(preset, options):
    # a user switches an option on in the recipe and gets a valid filter: tunable units, and both
    # ends of the screw travel far out of tune for all 200 units (OPTION_VALUES supplies the screw
    # model where the preset's own would leave a corner near-tuned)
    model = CouplingMatrixFilter(preset=preset, dtype="float64", **options)
    units = model.units(torch.arange(200))
    assert model.spec.passes(model.measure(model.tuned_screws(units), units)).all()
    for corner in (model.screw_low, model.screw_high):
        assert model.spec.worst_return_loss_db(model.measure(corner.expand(200, -1), units)).max() <= 3.0


def test_an_option_takes_the_presets_screw_model_for_it_unless_the_recipe_gives_one():
    assert OPTION_VALUES["chebyshev-8"]["coupling_screws"] == {"sensitivity": 0.15}
    assert CouplingMatrixFilter(preset="chebyshev-8").values["sensitivity"] == 0.1
    assert CouplingMatrixFilter(preset="chebyshev-8", coupling_screws=True).values["sensitivity"] == 0.15
    assert CouplingMatrixFilter(preset="chebyshev-8", port_coupling_screws=True).values["sensitivity"] == 0.12
    # both on: the later-listed option (coupling screws) wins
    both = CouplingMatrixFilter(preset="chebyshev-8", coupling_screws=True, port_coupling_screws=True)
    assert both.values["sensitivity"] == 0.15
    # the recipe's own value always wins, and is checked like any other
    assert CouplingMatrixFilter(preset="chebyshev-8", coupling_screws=True, sensitivity=0.2).values["sensitivity"] == 0.2
    with pytest.raises(FilterParameterError, match="filter.sensitivity: 0.1 leaves units near-tuned at the high"):
        CouplingMatrixFilter(preset="chebyshev-8", coupling_screws=True, sensitivity=0.1)


def test_units_built_only_for_evaluation_may_skip_the_corner_check_and_keep_their_physics():
    # a robustness sweep serves mismatched physics the training check would refuse; the units, their
    # z* and their sweeps are the same as the checked model's wherever that one builds
    with pytest.raises(FilterParameterError, match="near-tuned"):
        CouplingMatrixFilter(preset="chebyshev-8", coupling_screws=True, sensitivity=0.1)
    served = CouplingMatrixFilter(preset="chebyshev-8", coupling_screws=True, sensitivity=0.1, check_corners=False)
    units = served.units(torch.arange(8))
    assert served.spec.passes(served.measure(served.tuned_screws(units), units)).all()
    checked, unchecked = (CouplingMatrixFilter(preset="paper-4", check_corners=flag) for flag in (True, False))
    units = checked.units(torch.arange(4))
    z = checked.tuned_screws(units)
    assert torch.equal(z, unchecked.tuned_screws(unchecked.units(torch.arange(4))))
    assert torch.equal(checked.measure(z, units).s11, unchecked.measure(z, unchecked.units(torch.arange(4))).s11)


def test_the_corner_check_covers_the_manufacturing_spread_not_only_the_nominal_unit():
    # the old easy-2 (sensitivity 0.55, offset spread 0.5): the nominal unit is at 2.7 dB at the low
    # corner, but units tuned nearer that end stay up to 5.3 dB there (the worst of 200): refused ...
    old = {"preset": "easy-2", "offset_spread": 0.5, "sensitivity_spread": 0.1, "nonlinearity": 0.05}
    with pytest.raises(FilterParameterError) as info:
        CouplingMatrixFilter(**old, sensitivity=0.55)
    text = str(info.value)
    assert "filter.sensitivity: 0.55" in text and "2 standard deviations" in text and "2.73 dB for the nominal" in text
    needed = float(text.split("valid range is sensitivity >= ")[1].split(",")[0])
    assert 0.6 < needed < 0.8
    # ... and the value it names holds (it was checked before it was printed)
    CouplingMatrixFilter(**old, sensitivity=needed)
    # without a spread, only the nominal unit is checked
    model = CouplingMatrixFilter(preset="easy-2", sensitivity=0.55, offset_spread=0, sensitivity_spread=0)
    assert model.corner_spread_return_loss_db() == pytest.approx(model.corner_return_loss_db(), abs=1e-12)
    # the spread unit is at least as near tuned as the nominal one at both corners
    paper = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    for spread, nominal in zip(paper.corner_spread_return_loss_db(), paper.corner_return_loss_db()):
        assert spread >= nominal


def test_cavity_12_follows_the_ku_band_waveguide_filter():
    model = CouplingMatrixFilter(preset="cavity-12", dtype="float64")
    assert model.num_screws == 23 and model.screw_names[11:13] == ["R12", "C1-2"]
    f = model.frequencies_mhz
    assert f[0] == 12660.0 and f[-1] == 12800.0 and f[1] - f[0] == pytest.approx(0.28)  # every other CST point
    assert model.spec.passband_mhz == (12710.0, 12750.0)


def test_paper_4_resembles_the_paper():
    model = CouplingMatrixFilter(preset="paper-4", dtype="float64")
    assert model.num_screws == 4 and model.spec.return_loss_db == 20.0
    assert model.spec.passband_mhz == pytest.approx((731.0, 747.0))
    assert model.lam[model.spec.passband_mask(model.frequencies_mhz)].abs().max() <= 1.0 + 1e-12
    # an oracle moving 0.25 per screw needs roughly 10-20 moves from a uniform start
    units = model.units(torch.arange(500))
    starts = model.sample_screws(500, torch.Generator().manual_seed(1))
    steps = torch.ceil((starts - model.tuned_screws(units)).abs().max(dim=1).values / 0.25)
    assert 9 <= steps.median() <= 14 and steps.max() <= 20
    # a basin around z* passes: every point within +-0.1 screw units of a nominal unit
    nominal = CouplingMatrixFilter(preset="paper-4", dtype="float64", offset_spread=0, sensitivity_spread=0, coupling_error=0)
    unit = nominal.units([0])
    corners = torch.cartesian_prod(*[torch.tensor([-0.1, 0.1], dtype=torch.float64)] * 4)
    assert nominal.spec.passes(nominal.measure(corners, unit)).all()


def test_paper_4_with_coupling_screws_has_the_papers_seven_screws():
    model = CouplingMatrixFilter(preset="paper-4", coupling_screws=True)
    assert model.screw_names == ["R1", "R2", "R3", "R4", "C1-2", "C2-3", "C3-4"]


def test_the_folded_presets_put_zeros_where_asked_and_carry_rejection_masks():
    for preset in ("folded-4-2", "folded-6-2"):
        model = CouplingMatrixFilter(preset=preset, dtype="float64", q_unloaded=math.inf)
        zeros = torch.tensor(PRESETS[preset]["transmission_zeros_mhz"], dtype=torch.float64)
        s21 = response(model.ideal_matrix, model.plan.lam(zeros)).s21
        assert (20 * torch.log10(s21.abs())).max() < -150
        assert len(model.spec.rejection) == 2


def test_preset_values_are_overridable_and_a_missing_value_takes_the_presets():
    model = CouplingMatrixFilter(preset="paper-4", order=5, return_loss_db=18.0, num_points=101)
    assert model.order == 5 and model.num_screws == 5 and model.spec.return_loss_db == 18.0
    assert model.frequencies_mhz.shape == (101,)
    assert model.spec.passband_mhz == pytest.approx((731.0, 747.0))  # from the preset
    moved = CouplingMatrixFilter(preset="paper-4", centre_mhz=900.0)
    f1, f2 = moved.spec.passband_mhz
    assert math.sqrt(f1 * f2) == pytest.approx(900.0) and f2 - f1 == pytest.approx(16.0)


def test_without_a_preset_the_parameters_alone_build_a_filter():
    model = CouplingMatrixFilter(preset="none", order=3, passband_mhz=(1000.0, 1050.0), dtype="float64")
    assert model.order == 3 and model.plan.start_mhz == pytest.approx(975.0)  # span = 2 x bandwidth
    design_rl = GENERIC["design_return_loss_db"]
    assert torch.allclose(model.ideal_matrix, torch.as_tensor(chebyshev_chain_matrix(3, design_rl)))


def test_an_explicit_matrix_replaces_the_synthesis():
    matrix = chebyshev_chain_matrix(3, 26.0).tolist()
    # paper-4's screws (sensitivity 0.35) leave 3-pole units near-tuned at the low corner: bite harder
    model = CouplingMatrixFilter(matrix=matrix, sensitivity=0.5, dtype="float64")
    assert model.order == 3 and model.num_screws == 3
    assert torch.equal(model.ideal_matrix, torch.tensor(matrix, dtype=torch.float64))


def test_float32_and_float64_agree():
    a = CouplingMatrixFilter(preset="chebyshev-6", dtype="float32")
    b = CouplingMatrixFilter(preset="chebyshev-6", dtype="float64")
    ua, ub = a.units(torch.arange(16)), b.units(torch.arange(16))
    z = b.sample_screws(16, torch.Generator().manual_seed(3))
    sa, sb = a.measure(z, ua), b.measure(z, ub)
    assert (sa.s11.to(torch.complex128) - sb.s11).abs().max() < 1e-4


@pytest.mark.parametrize(
    "kwargs, names",
    [
        ({"q_unloaded": 0.0}, ["filter.q_unloaded", "greater than 0"]),
        ({"q_unloaded": -5.0}, ["filter.q_unloaded"]),
        ({"bandwidth_mhz": -16.0}, ["filter.bandwidth_mhz", "greater than 0"]),
        ({"passband_mhz": (747.0, 731.0)}, ["filter.passband_mhz", "upper edge"]),
        ({"transmission_zeros_mhz": [740.0]}, ["filter.transmission_zeros_mhz", "inside the passband 731-747"]),
        ({"transmission_zeros_mhz": [700.0, 710.0, 760.0, 770.0]}, ["filter.transmission_zeros_mhz", "at most 3"]),
        ({"num_screws": 5}, ["filter.num_screws", "4 resonator screws", "valid: 4"]),
        ({"num_screws": 5, "coupling_screws": True}, ["filter.num_screws", "3 coupling screws", "valid: 7"]),
        ({"screw_limits": [(-3.0, 3.0)] * 3}, ["filter.screw_limits", "give 4"]),
        ({"matrix": [[0, 1, 0], [1.1, 0, 1], [0, 1, 0]]}, ["filter.matrix", "symmetric", "[0][1]"]),
        ({"matrix": chebyshev_chain_matrix(3, 25).tolist(), "order": 4}, ["filter.matrix", "order = 4", "6 x 6"]),
        ({"preset": "paper4"}, ["filter.preset", "did you mean 'paper-4'?"]),
        ({"preset": None}, ["filter.order", "required without a preset"]),
        ({"preset": "none"}, ["filter.order", "filter.centre_mhz"]),
        ({"return_loss_db": 35.0}, ["filter.return_loss_db", "design_return_loss_db = 30"]),
        ({"nonlinearity": 0.5}, ["filter.nonlinearity", "0.5", "turns a screw back", "-0.3333 < nonlinearity < 0.3333"]),
        ({"nonlinearity": -0.2, "screw_limits": [(-1.0, 6.0)] * 4}, ["filter.nonlinearity", "at z = 6", "< 0.1667"]),
        ({"sensitivity": 0.15}, ["filter.sensitivity", "0.15", "near-tuned at the low", "valid range is sensitivity >="]),
        ({"span_mhz": 10.0}, ["filter.span_mhz", "does not cover the 16 MHz passband"]),
        ({"rejection_masks": [(600.0, 650.0, 30.0)]}, ["filter.rejection_masks[0]", "outside the sweep"]),
        ({"rejection_masks": [(740.0, 750.0, 30.0)]}, ["filter.rejection_masks[0]", "overlaps the passband"]),
        ({"insertion_loss_db": 0.01}, ["filter.return_loss_db", "misses the spec"]),
        ({"dtype": "float16"}, ["filter.dtype"]),
        ({"order": 4.5}, ["filter.order"]),
    ],
)
def test_bad_input_is_a_tunekit_error_naming_the_parameter(kwargs, names):
    with pytest.raises(TunekitError) as info:
        CouplingMatrixFilter(**kwargs)
    assert isinstance(info.value, FilterParameterError)
    for name in names:
        assert name in str(info.value)


def test_every_problem_is_reported_at_once():
    with pytest.raises(FilterParameterError) as info:
        CouplingMatrixFilter(q_unloaded=-1.0, bandwidth_mhz=-2.0, num_points=1)
    assert len(info.value.problems) == 3


def test_nan_never_leaves_measure_silently():
    model = CouplingMatrixFilter(preset="paper-4")
    units = model.units(torch.arange(3))
    screws = model.tuned_screws(units)
    screws[1, 2] = float("nan")
    with pytest.raises(NonFiniteResponseError) as info:
        model.measure(screws, units)
    text = str(info.value)
    assert "row 1" in text and "R3=nan" in text and "R1=" in text and "unit seed 1" in text


def test_screws_of_the_wrong_shape_are_refused_with_the_screw_names():
    model = CouplingMatrixFilter(preset="paper-4")
    with pytest.raises(TunekitError, match="R1, R2, R3, R4"):
        model.measure(torch.zeros(2, 3), model.units([0]))


def test_every_constructor_parameter_is_documented_for_tunekit_list():
    fields = params_model(CouplingMatrixFilter).model_fields
    assert fields and all(field.description for field in fields.values())


def test_it_registers_as_coupling_matrix_and_a_recipe_validates_its_parameters(fresh_plugins):
    from tunekit.errors import RecipeError
    from tunekit.recipe import recipe_from_dict

    assert "coupling-matrix" in fresh_plugins.registry("filter")
    recipe = recipe_from_dict({"filter": {"kind": "coupling-matrix", "preset": "easy-2", "q_unloaded": 2000.0}})
    model = recipe.build("filter", device="cpu")
    assert isinstance(model, CouplingMatrixFilter) and model.num_screws == 2
    with pytest.raises(RecipeError) as info:
        recipe_from_dict({"filter": {"kind": "coupling-matrix", "q_unloaded": -1.0, "preset": "paper4",
                                     "matrix": [[0, 1], [2, 0]]}})
    text = str(info.value)
    assert "filter.q_unloaded" in text and "filter.preset" in text and "did you mean 'paper-4'" in text
    assert "filter.matrix" in text and "symmetric" in text


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_the_model_runs_on_cuda_and_agrees_with_cpu():
    cpu = CouplingMatrixFilter(preset="chebyshev-8", dtype="float64")
    gpu = CouplingMatrixFilter(preset="chebyshev-8", dtype="float64", device="cuda")
    z = cpu.sample_screws(64, torch.Generator().manual_seed(0))
    a = cpu.measure(z, cpu.units(torch.arange(64)))
    b = gpu.measure(z.cuda(), gpu.units(torch.arange(64)))
    assert b.s11.device.type == "cuda"
    assert (a.s11 - b.s11.cpu()).abs().max() < 1e-9


@pytest.mark.parametrize("given, message", [
    ({"num_screws": 5}, "filter.num_screws: 5 does not match the design: order 4 gives 4 resonator screws; valid: 4"),
    ({"coupling_screws": True, "screw_limits": [[-3, 3]] * 4},
     "filter.screw_limits: 4 [low, high] pairs, but order 4 gives 4 resonator screws plus 3 coupling screws "
     "(coupling_screws = true); give 7"),
])
def test_a_screw_count_that_does_not_fit_the_design_is_named_alike_without_and_with_torch(given, message):
    from tunekit.filters.params import coupling_matrix_table_problems

    assert message in coupling_matrix_table_problems({"preset": "paper-4", **given})
    with pytest.raises(FilterParameterError, match=re.escape(message)):
        CouplingMatrixFilter(preset="paper-4", **given)
