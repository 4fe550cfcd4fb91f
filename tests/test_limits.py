"""Resource limits are declared once (``tunekit.limits``) and each refuses its input before anything is
allocated: a clear error naming the key or file and the limit, in a fraction of the memory the input asks for."""

import tracemalloc

import h5py
import numpy as np
import pytest

from tunekit import limits
from tunekit.agents.networks import mlp
from tunekit.data.dataset import DatasetError, read_dataset
from tunekit.data.importers import import_csv, import_touchstone
from tunekit.errors import RecipeError, TunekitError
from tunekit.recipe import load_recipe

RECIPE = """name = "small"
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[agent]
kind = "td3"
"""


def refused(call) -> tuple[str, int]:
    """The message of the ``TunekitError`` that ``call()`` raises, and the peak bytes Python allocated for it."""
    tracemalloc.start()
    try:
        with pytest.raises(TunekitError) as caught:
            call()
        return str(caught.value), tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_every_limit_is_a_positive_integer_named_in_capitals():
    names = [n for n in dir(limits) if n.isupper()]
    assert {"MAX_LIST_ITEMS", "MAX_HIDDEN_LAYERS", "MAX_LAYER_WIDTH", "MAX_ENV_STEPS", "MAX_SWEEP_POINTS",
            "MAX_RECORD_EXPANSION", "MAX_EXTENDS", "MAX_DEPTH", "MAX_JSON_BYTES"} <= set(names)
    assert all(isinstance(getattr(limits, n), int) and getattr(limits, n) > 0 for n in names)


# -- recipes -------------------------------------------------------------------------------------


def test_a_network_of_a_hundred_thousand_layers_is_refused_before_any_model_sees_it(fresh_plugins, write):
    path = write("r.toml", RECIPE + "hidden_dims = [" + ", ".join(["8"] * 100_000) + "]\n")
    message, peak = refused(lambda: load_recipe(path))
    assert "agent.hidden_dims (r.toml line 7): a list of 100,000 items, more than the 4,096 a recipe list may hold" in message
    assert peak < 200 << 20


@pytest.mark.parametrize("kind, key", [("td3", "hidden_dims"), ("ddpg", "hidden_dims"), ("dqn", "hidden_dims"),
                                       ("ppo", "actor_hidden_dims"), ("ppo", "critic_hidden_dims"),
                                       ("dagger", "hidden_dims")])
@pytest.mark.parametrize("value, said", [
    ([8] * 17, "at most 16 items"),
    ([5000], "less than or equal to 4096"),
    ([4096, 4096, 4096], "33,554,432 weights between them, more than the 16,777,216 a network may have"),
])
def test_every_agent_network_is_capped_in_layers_units_and_weights_naming_its_key(fresh_plugins, write, kind, key,
                                                                                 value, said):
    path = write("r.toml", RECIPE.replace('"td3"', f'"{kind}"'))
    with pytest.raises(RecipeError) as caught:
        load_recipe(path, [f"agent.{key}={value}"])
    assert f"agent.{key}" in str(caught.value) and said in str(caught.value)


def test_the_paper_network_and_the_shipped_ones_stay_within_the_caps(fresh_plugins, write):
    load_recipe(write("r.toml", RECIPE), ["agent.hidden_dims=[300, 600]"])
    load_recipe(write("r.toml", RECIPE), ["agent.hidden_dims=[4096, 4096]"])  # exactly at the weight cap


def test_the_transfer_inverse_model_is_capped_too():
    from pydantic import ValidationError

    from tunekit.settings import InverseSettings

    with pytest.raises(ValidationError, match="at most 16 items"):
        InverseSettings(hidden=[8] * 17)


def test_mlp_refuses_a_network_past_the_caps_before_allocating():
    with pytest.raises(TunekitError, match="at most 16 hidden layers of 1 to 4096 units"):
        mlp(4, [8] * 1_000_000, 2)


@pytest.mark.parametrize("override, said", [
    ("train.env_steps=1000000000000000000", "train.env_steps (override 'train.env_steps=1000000000000000000'): Input "
                                            "should be less than or equal to 10000000000, got 1000000000000000000; "
                                            "valid: 1 to 10000000000"),
    ("train.episodes=0", "valid: 1 to 1000000000"),
    ("eval.unit_seeds=[]", "eval.unit_seeds (override 'eval.unit_seeds=[]'): List should have at least 1 item "
                           "after validation, not 0, got []; valid: 1 to 4096 items"),
    ("eval.unit_seeds=[-1]", "eval.unit_seeds.0"),
    ("eval.unit_seeds=[2147483648]", "less than 2147483648"),
    ("eval.episodes=10000000", "valid: 1 to 1000000"),
])
def test_budgets_out_of_their_range_are_refused_with_the_valid_range(fresh_plugins, write, override, said):
    with pytest.raises(RecipeError) as caught:
        load_recipe(write("r.toml", RECIPE), [override])
    assert said in str(caught.value)


def test_a_recipe_file_larger_than_any_recipe_is_refused_unread(toy_plugins, tmp_path):
    path = tmp_path / "r.toml"
    path.write_bytes(b"# " + b"x" * limits.MAX_RECIPE_BYTES + b"\n")
    with pytest.raises(RecipeError, match=r"the file holds 4 MiB, more than the 4 MiB a recipe may have"):
        load_recipe(path)


# -- sweeps ------------------------------------------------------------------------------------------


def test_a_touchstone_sweep_of_a_million_points_is_refused_line_by_line(tmp_path):
    folder = tmp_path / "sweeps"
    folder.mkdir()
    with open(folder / "a.s1p", "w") as handle:
        handle.write("# MHz S RI R 50\n")
        for k in range(1_000_000):
            handle.write(f"{100 + k * 1e-3:.3f} 0.1 0.0\n")
    (tmp_path / "t.csv").write_text("file,x\na.s1p,0.1\n")
    message, peak = refused(lambda: import_touchstone(folder, table=tmp_path / "t.csv"))
    assert "line 100003: more than 100,001 frequency points, the most a sweep may have" in message
    assert peak < 64 << 20  # the points read so far, not the million scikit-rf would hold


def test_a_touchstone_line_longer_than_any_measurement_is_refused(tmp_path):
    folder = tmp_path / "sweeps"
    folder.mkdir()
    (folder / "a.s1p").write_text("# MHz S RI R 50\n" + "1" * (limits.MAX_LINE_CHARS + 10) + "\n")
    (tmp_path / "t.csv").write_text("file,x\na.s1p,0.1\n")
    with pytest.raises(DatasetError, match=r"a.s1p' line 2 is longer than 16 MiB"):
        import_touchstone(folder, table=tmp_path / "t.csv")


def test_a_csv_of_more_points_than_a_sweep_has_is_refused_at_its_header(tmp_path):
    points = limits.MAX_SWEEP_POINTS + 1
    header = ["a"] + [f"S11_dB@{100 + k * 1e-3:.3f}" for k in range(points)]
    (tmp_path / "in.csv").write_text(",".join(header) + "\n" + ",".join(["0"] * len(header)) + "\n")
    with pytest.raises(DatasetError, match=r"100,002 S11_dB columns, more than the 100,001 frequency points"):
        import_csv(tmp_path / "in.csv")


def test_a_large_csv_imports_in_chunks_with_every_row(tmp_path):
    rows = 3 * 4096 + 5  # more than two chunks of rows
    grid = np.linspace(730.0, 750.0, 3)
    lines = ["a," + ",".join(f"S11_re@{f:g},S11_im@{f:g}" for f in grid)]
    lines += [f"{k}," + ",".join(["0.5,0.1"] * 3) for k in range(rows)]
    (tmp_path / "in.csv").write_text("\n".join(lines) + "\n")
    data = import_csv(tmp_path / "in.csv")
    assert data.num_pairs == rows and np.array_equal(data.screws[:, 0], np.arange(rows))


def test_a_data_set_declaring_more_points_or_rows_than_its_file_holds_is_refused_unread(tmp_path):
    path = tmp_path / "d.h5"
    with h5py.File(path, "w") as f:
        f.attrs.update(format="tunekit-dataset", format_version=1, num_pairs=1_000_000, screw_names='["a"]',
                       spec="null", extra="{}")
        f["frequencies_mhz"] = np.linspace(1, 2, 1000)
        f["screw_low"], f["screw_high"] = np.array([-1.0]), np.array([1.0])
        f.create_dataset("screws", shape=(1_000_000, 1), dtype=np.float64, chunks=(4096, 1))  # never written:
        f.create_dataset("s11", shape=(1_000_000, 1000), dtype=np.complex128, chunks=(64, 1000))  # no storage
    message, peak = refused(lambda: read_dataset(path))
    assert "its arrays declare 14.9 GiB for 1,000,000 pairs in a" in message and peak < 16 << 20
