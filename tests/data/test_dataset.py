"""The HDF5 data set: round trips, provenance, appending whole chunks, resuming, refusing bad files."""

import json

import h5py
import numpy as np
import pytest
import torch

import tunekit
from tests.data.helpers import easy_recipe, sample_easy
from tunekit.data.dataset import Dataset, DatasetError, DatasetWriter, read_dataset, write_dataset
from tunekit.data.sampling import sample_dataset, uniform_screws
from tunekit.errors import WriteError


def test_sample_save_load_gives_back_the_measured_arrays(tmp_path):
    data = sample_easy(tmp_path / "pairs.h5", 150, chunk_pairs=64)
    model = easy_recipe().build("filter")
    units = model.units(torch.tensor([0]))
    expected = uniform_screws(model.screw_low.double().numpy(), model.screw_high.double().numpy(), 3, 0, 150, 64)
    # measured in the sampler's chunks of 64: the last 22 take the small-batch response path, which
    # agrees with the large-batch one to float tolerance, not bit for bit
    screws = torch.as_tensor(expected, dtype=model.dtype)
    parts = [model.measure(screws[i:i + 64], units.expand(len(screws[i:i + 64]))) for i in range(0, 150, 64)]
    sweep = type(parts[0])(parts[0].frequencies_mhz, torch.cat([p.s11 for p in parts]), torch.cat([p.s21 for p in parts]))

    assert data.num_pairs == 150 and data.screws.shape == (150, 2)
    np.testing.assert_array_equal(data.screws, expected)
    np.testing.assert_array_equal(data.s11, sweep.s11.numpy().astype(np.complex128))
    np.testing.assert_array_equal(data.s21, sweep.s21.numpy().astype(np.complex128))
    np.testing.assert_array_equal(data.frequencies_mhz, model.frequencies_mhz.double().numpy())
    assert data.screw_names == model.screw_names
    np.testing.assert_array_equal(data.screw_low, [-3, -3])
    assert data.spec == model.spec
    assert data.source == "sample" and data.tunekit_version == tunekit.__version__
    assert data.extra["unit_seed"] == 0 and data.extra["sampling_seed"] == 3
    np.testing.assert_allclose(data.extra["tuned_screws"], model.tuned_screws(units)[0].numpy(), rtol=1e-6)
    assert 'preset = "easy-2"' in data.recipe
    # the resolved recipe and spec travel as attributes any HDF5 tool can read
    with h5py.File(tmp_path / "pairs.h5") as f:
        assert f.attrs["format"] == "tunekit-dataset" and f.attrs["num_pairs"] == 150
        assert json.loads(f.attrs["spec"])["passband_mhz"] == [731.0, 747.0]


def test_an_interrupted_collection_resumes_to_the_same_pairs(tmp_path):
    whole = sample_easy(tmp_path / "whole.h5", 200, chunk_pairs=64)
    sample_easy(tmp_path / "parts.h5", 70, chunk_pairs=64)  # stops mid-chunk
    resumed = sample_easy(tmp_path / "parts.h5", 200, chunk_pairs=64)
    np.testing.assert_array_equal(resumed.screws, whole.screws)
    np.testing.assert_array_equal(resumed.s11, whole.s11)


def test_rows_of_an_unfinished_chunk_are_ignored_and_overwritten(tmp_path):
    path = tmp_path / "pairs.h5"
    whole = sample_easy(path, 128, chunk_pairs=64)
    with h5py.File(path, "r+") as f:  # a chunk written but cut off before it was committed
        f.attrs["num_pairs"] = 64
        f["s11"][64:] = 0
    assert read_dataset(path).num_pairs == 64
    resumed = sample_easy(path, 128, chunk_pairs=64)
    np.testing.assert_array_equal(resumed.s11, whole.s11)


def test_resuming_with_other_settings_is_refused(tmp_path):
    path = tmp_path / "pairs.h5"
    sample_easy(path, 10)
    with pytest.raises(DatasetError, match="cannot be resumed.*filter"):
        sample_easy(path, 20, sensitivity=0.8)
    with pytest.raises(DatasetError, match="chunk_pairs"):
        sample_easy(path, 20, chunk_pairs=32)
    assert read_dataset(path).num_pairs == 10


def test_write_dataset_round_trip_and_subset(tmp_path):
    rng = np.random.default_rng(0)
    data = Dataset(np.linspace(1, 2, 5), rng.random((6, 3)), rng.random((6, 5)) + 1j * rng.random((6, 5)), None,
                   ["a", "b", "c"], np.zeros(3), np.ones(3), screw_unit="mm", source="csv", extra={"k": [1, 2]})
    back = read_dataset(write_dataset(tmp_path / "d.h5", data))
    np.testing.assert_array_equal(back.s11, data.s11)
    assert back.s21 is None and back.spec is None and back.screw_unit == "mm" and back.extra == {"k": [1, 2]}
    assert back.subset([0, 2]).num_pairs == 2
    assert not list(tmp_path.glob(".*tmp"))


def test_a_failed_write_leaves_nothing(tmp_path, monkeypatch):
    data = Dataset(np.linspace(1, 2, 5), np.zeros((1, 1)), np.zeros((1, 5)), None, ["a"], [0.0], [1.0])

    def broken(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(DatasetWriter, "append", broken)
    with pytest.raises(WriteError, match=r"cannot write '.*d\.h5': disk full; .* free on its file system"):
        write_dataset(tmp_path / "d.h5", data)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(s11=np.full((2, 4), np.nan)), "s11 of pair 0 holds NaN"),
        (dict(frequencies_mhz=[1, 3, 2, 4]), r"point 3 \(2 MHz\) does not exceed point 2 before it \(3 MHz\).*strictly increasing"),
        (dict(frequencies_mhz=[1, 2, 3, np.inf]), "point 4 is inf MHz, not a finite frequency"),
        (dict(frequencies_mhz=[-1, 2, 3, 4]), "point 1 is -1 MHz, not a positive frequency"),
        (dict(screw_low=[1.0], screw_high=[0.0]), "upper limit must exceed"),
        (dict(s11=np.zeros((2, 3))), "shape"),
    ],
)
def test_inconsistent_arrays_are_refused(change, message):
    values = dict(frequencies_mhz=[1, 2, 3, 4], screws=np.zeros((2, 1)), s11=np.zeros((2, 4)), s21=None, screw_names=["a"],
                  screw_low=[0.0], screw_high=[1.0])
    with pytest.raises(DatasetError, match=message):
        Dataset(**{**values, **change})


def test_files_that_are_not_data_sets_are_named(tmp_path):
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(DatasetError, match="text.h5.*cannot be opened as HDF5"):
        read_dataset(tmp_path / "text.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(DatasetError, match="other.h5.*not a tunekit data set"):
        read_dataset(tmp_path / "other.h5")
    with pytest.raises(DatasetError, match="missing.h5.*does not exist"):
        read_dataset(tmp_path / "missing.h5")


def test_sampling_validates_its_arguments(tmp_path):
    with pytest.raises(DatasetError, match="--pairs"):
        sample_dataset(easy_recipe(), 0, tmp_path / "x.h5")


def test_sampling_a_bench_measures_one_state_after_another(tmp_path):
    from tunekit.hardware.loopback import LoopbackBench
    from tunekit.recipe import recipe_from_dict

    fast = {"vna": {"timeout_s": 1.0, "sweep_timeout_s": 2.0}, "robot": {"timeout_s": 1.0, "motion_timeout_s": 2.0}}
    with LoopbackBench(preset="easy-2", unit_seed=3, lifetime_s=60) as loop:
        recipe = recipe_from_dict({"seed": 5, "hardware": loop.bench_table(fsync=False, max_move=3.0, **fast)})
        result = sample_dataset(recipe, 5, tmp_path / "bench.h5", chunk_pairs=3, live=False)
        truth = loop.model
    data = read_dataset(tmp_path / "bench.h5")
    assert result["num_pairs"] == 5 and data.extra["hardware"]["kind"] == "bench"
    assert (tmp_path / "bench-journal").is_dir()
    assert np.abs(data.screws - uniform_screws(data.screw_low, data.screw_high, 5, 0, 5, 3)).max() < 1e-4
    expected = truth.measure(torch.as_tensor(data.screws, dtype=truth.dtype), truth.units(torch.tensor([3])).expand(5))
    np.testing.assert_allclose(np.abs(data.s11), np.abs(expected.s11.numpy()), atol=1e-4)
