"""Random and mutated files fed to the loaders: a clean TunekitError with a message, or a valid result; never a traceback.

Every kind of file tunekit reads: recipes, CSV and Touchstone imports, HDF5 data sets, and the records
it reads back (run.json, summary.json, study.json, checkpoints), each parsed into its typed model.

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
hidden_dims = [8]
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
@given(key=st.sampled_from(["agent.gamma", "agent.actor_learning_rate", "agent.batch_size", "agent.hidden_dims", "env.step_size",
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


# -- records tunekit reads back: run.json, summary.json, checkpoints, study.json ------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=8,
)


def records_of(keys: list[str]):
    """Objects with some of ``keys`` (the record's own) and a stray one, each with any JSON value."""
    return st.dictionaries(st.sampled_from([*keys, "stray"]), JSON_VALUES, max_size=len(keys) + 1)


RUN_KEYS = ["tunekit_version", "versions", "plugins", "recipe", "seed", "overrides", "device", "command", "host", "pid",
            "started", "ended", "status", "resumes", "error", "reason", "seconds"]


def _read_record(tmp_path, name, content, read):
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else json.dumps(content).encode())
    try:
        return read()
    except TunekitError as exc:
        message = str(exc)
        assert message.strip() and name in message, message  # the file is named
        return None


@FAST
@given(content=st.one_of(records_of(RUN_KEYS), JSON_VALUES, st.binary(max_size=200)))
@example(content={"pid": 10**30, "status": "running", "host": "x"})
@example(content={"pid": -1, "status": "running"})
@example(content={"resumes": "not a list"})
@example(content={"device": "rm -rf /"})
@example(content={"device": 5})
def test_any_run_json_reads_as_a_run_info_or_is_refused_naming_the_file(tmp_path, content):
    from tunekit.runfolder import RunFolder

    folder = RunFolder(tmp_path)
    info = _read_record(tmp_path, "run.json", content, folder.read_info)
    if info is not None:  # what passed is what running_process and resume use, safely
        assert info.pid is None or 1 <= info.pid < 2**31
        assert info.device is None or info.device in ("cpu", "mps") or info.device.startswith("cuda")
        assert isinstance(info.resumes, list) and folder.running_process()[0] in ("alive", "stale", "not-running")


@FAST
@given(content=st.one_of(records_of(["agent", "filter", "eval", "train", "plots", "results"]),
                         st.fixed_dictionaries({}, optional={"eval": records_of(["success_rate", "mean_steps", "episodes"]),
                                                             "train": records_of(["env_steps", "episodes"])}),
                         st.binary(max_size=200)))
def test_any_summary_json_reads_as_a_run_summary_or_is_refused_naming_the_file(tmp_path, content):
    from tunekit.runfolder import RunFolder

    summary = _read_record(tmp_path, "summary.json", content, RunFolder(tmp_path).read_summary)
    if summary is not None and summary.eval is not None and summary.eval.success_rate is not None:
        assert 0 <= summary.eval.success_rate <= 1


@FAST
@given(content=st.one_of(records_of(["study", "recipe", "overrides", "storage", "objectives", "trials"]),
                         st.binary(max_size=200)))
@example(content={"study": "../../x"})
def test_any_study_json_reads_as_a_study_info_or_is_refused_naming_the_file(tmp_path, content):
    from tunekit.procedures.tune import read_study_info
    from tunekit.safety import is_slug

    info = _read_record(tmp_path, "study.json", content, lambda: read_study_info(tmp_path))
    if info is not None:
        assert is_slug(info.study)


def _checkpoint() -> dict:
    import torch

    return {"format": 1,
            "fingerprint": {"filter": {"kind": "coupling-matrix", "preset": "easy-2"}, "agent": "td3", "num_screws": 2,
                            "observation_dim": 4, "num_points": 41, "frequencies_mhz": [730.0, 750.0],
                            "observation": {"kind": "pca"}, "rewards": {"goal": {"kind": "goal", "weight": 1.0}}},
            "agent": {"algorithm": "td3", "actor": {"0.weight": torch.zeros(2, 2)}},
            "observation": {"mean": torch.zeros(3)}, "env": {"steps": torch.zeros(2)},
            "loop": {"env_steps": 4, "episodes": 1, "metrics_rows": 2, "seconds": 0.5, "tests": [], "next_test_at": 2,
                     "next_checkpoint_at": 2, "stopped_early": False, "loss_sums": {}, "loss_count": 0, "stats": {}},
            "rng": {"torch": torch.zeros(4, dtype=torch.uint8)}}


CHECKPOINT_PATHS = [("format",), ("fingerprint",), ("fingerprint", "filter"), ("fingerprint", "num_screws"),
                    ("fingerprint", "frequencies_mhz"), ("fingerprint", "rewards"), ("agent",), ("loop",),
                    ("loop", "env_steps"), ("loop", "tests"), ("loop", "loss_sums"), ("rng",), ("observation",)]


@FAST
@given(where=st.sampled_from(CHECKPOINT_PATHS), value=st.one_of(JSON_VALUES, st.just("<drop>")))
@example(where=("fingerprint",), value="a string")
@example(where=("fingerprint",), value={})
@example(where=("agent",), value="<drop>")
def test_any_checkpoint_reads_as_a_checkpoint_or_is_refused_naming_the_file(tmp_path, where, value):
    import torch

    from tunekit.runs.checkpoint import load_checkpoint

    state = _checkpoint()
    node = state
    for key in where[:-1]:
        node = node[key]
    if value == "<drop>":
        node.pop(where[-1])
    else:
        node[where[-1]] = value
    torch.save(state, tmp_path / "last.pt")
    loaded = refused_cleanly(lambda: load_checkpoint(tmp_path / "last.pt"))
    if loaded is not None:  # what the loaders index is there, with its type
        assert isinstance(loaded["agent"], dict) and isinstance(loaded["fingerprint"]["filter"]["kind"], str)
        assert isinstance(loaded["fingerprint"]["num_screws"], int)


def _checkpoint_bytes() -> bytes:
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(_checkpoint(), buffer)
    return buffer.getvalue()


@FAST
@given(data=st.data())
def test_a_checkpoint_with_damaged_bytes_reads_or_is_refused_with_a_message(tmp_path, data):
    from tunekit.runs.checkpoint import load_checkpoint

    original = bytearray(_checkpoint_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(original) - 1))
        original[at] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        del original[data.draw(st.integers(0, len(original) - 1)):]
    (tmp_path / "last.pt").write_bytes(bytes(original))
    refused_cleanly(lambda: load_checkpoint(tmp_path / "last.pt"))
