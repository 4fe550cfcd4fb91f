"""The surrogate filter model: fitted to sampled pairs, saved, loaded by a recipe, run batched like any filter."""

import numpy as np
import pytest
import torch

import tunekit
from tests.data.helpers import one_thread, sample_easy
from tunekit.data.fitting import FitSettings, fit_surrogate, split_rows
from tunekit.data.surrogate import SurrogateFileError, SurrogateFilter
from tunekit.recipe import recipe_from_dict
from tunekit.testing import check_filter_model

# Stated accuracy of a small fit (300 pairs of easy-2, 41 points, 64x64 MLP, 300 epochs, ~4 s on one
# core): S11 within 0.4 dB on average and 1.5 dB at the 95th percentile on the held-out pairs.
SMALL_FIT = FitSettings(hidden=[64, 64], max_epochs=300, batch_size=64, seed=0)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("surrogate")
    with one_thread():
        data = sample_easy(folder / "pairs.h5", 300)
        result = fit_surrogate(data, SMALL_FIT)
    path = result.save(folder / "model.pt")
    return data, result, path



def test_a_small_fit_reaches_the_stated_validation_error(fitted):
    _, result, _ = fitted
    report = result.report
    assert report["num_validation"] == 60 and report["num_train"] == 240
    assert report["s11_db_error_mean"] < 0.4
    assert report["s11_db_error_p95"] < 1.5
    assert report["worst_return_loss_error_db_p95"] < 1.0
    assert report["s11_db_error_worst"] >= report["s11_db_error_p95"] >= report["s11_db_error_mean"]


def test_the_validation_pairs_are_held_out(fitted):
    data, result, _ = fitted
    train, validation = split_rows(data.num_pairs, 0.2, 0)
    np.testing.assert_array_equal(result.validation_rows, validation)
    assert not set(train) & set(validation) and len(train) + len(validation) == data.num_pairs


def test_a_recipe_loads_the_file_and_it_runs_batched(fitted):
    data, result, path = fitted
    recipe = recipe_from_dict({"filter": {"kind": "surrogate", "path": str(path)}})
    model = recipe.build("filter")
    assert model.num_screws == 2 and model.screw_names == data.screw_names
    assert model.spec == data.spec
    np.testing.assert_allclose(model.frequencies_mhz.numpy(), data.frequencies_mhz, rtol=1e-6)
    units = model.units(torch.arange(5))
    sweep = model.measure(torch.as_tensor(data.screws[:5], dtype=torch.float32), units)
    assert sweep.s11.shape == (5, 41) and sweep.s21.shape == (5, 41)
    np.testing.assert_allclose(sweep.s11.numpy(), result.predict(data.screws[:5])["s11"], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(model.tuned_screws(units).numpy(), np.tile(data.extra["tuned_screws"], (5, 1)), rtol=1e-6)


def test_it_passes_the_filter_model_contract(fitted):
    # a fitted surrogate only approximates a passive filter, and its tuned state is the true unit's
    check_filter_model(SurrogateFilter, {"path": str(fitted[2])}, passive=False, tuned_meets_spec=False)


def test_pca_basis_and_db_target(fitted):
    data, _, _ = fitted
    pca = fit_surrogate(data, FitSettings(hidden=[64, 64], max_epochs=150, batch_size=64, pca_components=8))
    assert pca.network.pca_basis.shape == (8, 4 * 41)
    assert pca.report["s11_db_error_mean"] < 0.8
    db = fit_surrogate(data, FitSettings(hidden=[32], max_epochs=20, target="db", include_s21=False))
    predicted = db.predict(data.screws[:3])
    assert set(predicted) == {"s11"} and np.allclose(np.angle(predicted["s11"]), 0)


def test_a_file_from_another_version_is_refused_unless_allowed(fitted, tmp_path):
    payload = torch.load(fitted[2], weights_only=True)
    payload["tunekit_version"] = "0.0.1"
    torch.save(payload, tmp_path / "old.pt")
    with pytest.raises(SurrogateFileError, match=r"old.pt' was written by tunekit 0.0.1, this is tunekit "
                                                 + tunekit.__version__.replace(".", r"\.") + ".*allow_other_version"):
        SurrogateFilter(str(tmp_path / "old.pt"))
    with pytest.warns(UserWarning, match="written by tunekit 0.0.1"):
        SurrogateFilter(str(tmp_path / "old.pt"), allow_other_version=True)
    payload["format_version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(SurrogateFileError, match="future.pt' has format_version 99"):
        SurrogateFilter(str(tmp_path / "future.pt"))


def test_a_file_for_another_screw_count_is_refused(fitted, tmp_path):
    with pytest.raises(SurrogateFileError, match=r"models 2 screws \(R1, R2\) but the recipe's filter.num_screws is 4"):
        SurrogateFilter(str(fitted[2]), num_screws=4)
    payload = torch.load(fitted[2], weights_only=True)
    payload["num_screws"] = 3
    torch.save(payload, tmp_path / "damaged.pt")
    with pytest.raises(SurrogateFileError, match=r"damaged.pt': its network takes 2 inputs but key 'num_screws' says 3"):
        SurrogateFilter(str(tmp_path / "damaged.pt"))


def test_files_that_are_not_surrogates(tmp_path):
    with pytest.raises(SurrogateFileError, match=r"missing.pt' does not exist; fit one with"):
        SurrogateFilter(str(tmp_path / "missing.pt"))
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(SurrogateFileError, match=r"junk.pt' cannot be read by torch.load"):
        SurrogateFilter(str(tmp_path / "junk.pt"))
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(SurrogateFileError, match=r"other.pt' is not a tunekit surrogate"):
        SurrogateFilter(str(tmp_path / "other.pt"))


def test_saving_is_atomic_and_the_plot_is_written(fitted, tmp_path):
    _, result, _ = fitted
    path = result.save(tmp_path / "sub" / "m.pt")
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.pt"]
    plot = result.plot(tmp_path / "m.png")
    assert plot.stat().st_size > 10_000
