"""Random and mutated files fed to the loaders: a clean TunekitError with a message, or a valid result; never a traceback.

Property-based (hypothesis), kept fast: small examples, few of them, no deadline (the machine is
shared). The counted version of these cases, with the CLI's exit codes, is
``benchmarks/hostile_input.py``.
"""

import json

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tunekit.data.dataset import DatasetError, read_dataset
from tunekit.data.importers import import_csv, import_touchstone
from tunekit.errors import RecipeError, TunekitError
from tunekit.recipe import load_recipe

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

RECIPE = """name = "small"
seed = 1
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "pca"
n_components = 4
num_samples = 50
[reward.direction]
kind = "direction"
weight = 10.0
[agent]
kind = "td3"
hidden = [8]
gamma = 0.9
[env]
num_envs = 2
step_size = 0.25
"""

CSV = "a,b,S11_re@730,S11_re@740,S11_im@730,S11_im@740\n0,0.5,0.1,0.2,0.0,0.1\n1,-0.5,0.3,0.2,0.1,0.0\n"

S1P = "! a sweep\n# MHz S RI R 50\n" + "".join(f"{730 + 2 * i} {0.1 * i:.3f} {-0.05 * i:.3f}\n" for i in range(5))


def mutations(text: str):
    """``text`` with a few bytes replaced, inserted or deleted, or cut short."""
    data = text.encode()

    @st.composite
    def mutate(draw):
        out = bytearray(data)
        for _ in range(draw(st.integers(1, 4))):
            kind = draw(st.sampled_from(["replace", "insert", "delete", "truncate"]))
            at = draw(st.integers(0, max(len(out) - 1, 0)))
            byte = draw(st.integers(0, 255))
            if kind == "replace" and out:
                out[at] = byte
            elif kind == "insert":
                out.insert(at, byte)
            elif kind == "delete" and out:
                del out[at]
            else:
                del out[at:]
        return bytes(out)

    return mutate()


def refused_cleanly(call):
    """``call()`` either succeeds or raises a TunekitError with a message; anything else fails the test."""
    try:
        return call()
    except TunekitError as exc:
        assert str(exc).strip(), "an error without a message"
        return None


# -- recipes -----------------------------------------------------------------------------------


@FAST
@given(content=st.one_of(st.binary(max_size=300), mutations(RECIPE)))
def test_random_and_mutated_recipes_validate_or_are_refused_with_a_message(tmp_path, content):
    path = tmp_path / "r.toml"
    path.write_bytes(content)
    refused_cleanly(lambda: load_recipe(path))


@FAST
@given(key=st.sampled_from(["agent.gamma", "agent.lr_actor", "agent.batch_size", "agent.hidden", "env.step_size",
                            "env.num_envs", "reward.direction.weight", "observation.n_components", "seed", "name"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12),
                       st.text(max_size=20), st.lists(st.integers(-5, 5), max_size=3)))
def test_any_override_value_is_valid_or_refused_with_the_key_named(tmp_path, key, value):
    path = tmp_path / "r.toml"
    path.write_text(RECIPE)
    literal = json.dumps(value) if not isinstance(value, float) or np.isfinite(value) else str(value)  # inf, -inf, nan
    try:
        recipe = load_recipe(path, [f"{key}={literal}"])
    except RecipeError as exc:
        assert key in str(exc), str(exc)
        return
    for table in ("agent", "observation", "filter"):  # what passed validation holds only finite numbers
        for field, v in recipe.component(table).params.model_dump().items():
            if isinstance(v, float):
                assert np.isfinite(v), f"{table}.{field} = {v} passed validation"


# -- CSV ---------------------------------------------------------------------------------------


@FAST
@given(content=st.one_of(st.binary(max_size=300), mutations(CSV)))
@example(content=b"a,b,S11_re@e30,S11_re@740,S11_im@730,S11_im@740\n0,0.5,0.1,0.2,0.0,0.1\n")  # a frequency "e30"
def test_random_and_mutated_csv_import_or_are_refused_with_a_message(tmp_path, content):
    (tmp_path / "in.csv").write_bytes(content)
    data = refused_cleanly(lambda: import_csv(tmp_path / "in.csv"))
    if data is not None:
        assert np.all(np.isfinite(data.screws)) and np.all(np.isfinite(data.s11))
        assert np.all(np.diff(data.frequencies_mhz) > 0)


# -- Touchstone --------------------------------------------------------------------------------


@FAST
@given(content=st.one_of(st.binary(max_size=200), mutations(S1P)))
def test_random_and_mutated_touchstone_import_or_are_refused_with_a_message(tmp_path, content):
    folder = tmp_path / "sweeps"
    folder.mkdir(exist_ok=True)
    (folder / "a.s1p").write_bytes(content)
    (folder / "b.s1p").write_text(S1P)
    (tmp_path / "t.csv").write_text("file,x\na.s1p,0.1\nb.s1p,0.2\n")
    data = refused_cleanly(lambda: import_touchstone(folder, table=tmp_path / "t.csv"))
    if data is not None:  # never fewer points than the good file holds: nothing dropped silently
        assert data.num_points == 5 and np.all(np.diff(data.frequencies_mhz) > 0)


@pytest.mark.parametrize("rows, line", [([0, 2, 1, 3, 4], 4), ([0, 1, 1, 3, 4], 4), ([4, 3, 2, 1, 0], 3)])
def test_touchstone_frequencies_that_do_not_increase_are_refused_with_the_line(tmp_path, rows, line):
    folder = tmp_path / "sweeps"
    folder.mkdir()
    (folder / "a.s1p").write_text("# MHz S RI R 50\n" + "".join(f"{730 + 2 * i} 0.1 0.0\n" for i in rows))
    (tmp_path / "t.csv").write_text("file,x\na.s1p,0.1\n")
    with pytest.raises(DatasetError, match=rf"a.s1p' line {line}: frequency .* does not increase"):
        import_touchstone(folder, table=tmp_path / "t.csv")


# -- HDF5 --------------------------------------------------------------------------------------


def _dataset_file(path):
    with h5py.File(path, "w") as f:
        f.attrs.update(format="tunekit-dataset", format_version=1, num_pairs=2, screw_names='["a"]', spec="null", extra="{}")
        f["frequencies_mhz"] = np.linspace(730.0, 750.0, 3)
        f["screw_low"], f["screw_high"] = np.array([-1.0]), np.array([1.0])
        f["screws"] = np.zeros((2, 1))
        f["s11"] = np.zeros((2, 3), dtype=np.complex128)


ATTRIBUTE_VALUES = st.one_of(st.integers(-5, 100), st.floats(allow_nan=True),
                             st.text(st.characters(exclude_characters="\x00"), max_size=8),  # h5py cannot store NUL
                             st.sampled_from(["{oops", "[1]", "null", '["a", "b"]']))


@FAST
@given(changes=st.dictionaries(st.sampled_from(["format", "format_version", "num_pairs", "screw_names", "spec", "extra"]),
                               st.one_of(st.none(), ATTRIBUTE_VALUES), max_size=3),
       drop=st.lists(st.sampled_from(["screws", "s11", "frequencies_mhz", "screw_low"]), max_size=2))
@example(changes={"screw_names": "null"}, drop=[])
@example(changes={"extra": "[1]"}, drop=[])
def test_mutated_hdf5_data_sets_read_or_are_refused_with_a_message(tmp_path, changes, drop):
    path = tmp_path / "d.h5"
    _dataset_file(path)
    with h5py.File(path, "r+") as f:
        for key, value in changes.items():
            if value is None:
                f.attrs.pop(key, None)
            else:
                f.attrs[key] = value
        for key in drop:
            if key in f:
                del f[key]
    data = refused_cleanly(lambda: read_dataset(path))
    if data is not None:
        assert data.num_pairs == data.screws.shape[0] == data.s11.shape[0]


@pytest.mark.parametrize("change, message", [
    (lambda f: f.attrs.pop("num_pairs"), "lacks the attribute 'num_pairs'"),
    (lambda f: f.attrs.__setitem__("format_version", "1"), "attribute 'format_version' is '1', not an integer"),
    (lambda f: f.attrs.__setitem__("num_pairs", 9), "num_pairs = 9, but the arrays hold 2 rows"),
])
def test_damaged_hdf5_attributes_are_named(tmp_path, change, message):
    _dataset_file(tmp_path / "d.h5")
    with h5py.File(tmp_path / "d.h5", "r+") as f:
        change(f)
    with pytest.raises(DatasetError, match=message):
        read_dataset(tmp_path / "d.h5")
