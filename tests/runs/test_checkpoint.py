"""Checkpoints are read back through their typed model: a damaged or foreign one is refused with the file
and the key named (exit 2), never a KeyError or TypeError; a zip bomb is refused before it is inflated."""

import json
import shutil
import zipfile

import pytest
import torch
from click.testing import CliRunner

from tunekit.cli import cli
from tunekit.errors import TunekitError
from tunekit.experiment import runner
from tunekit.recipe import recipe_from_dict
from tunekit.records import RecordError
from tunekit.runs.checkpoint import load_checkpoint
from tunekit.safety import UnsafeFileError, load_tensors

SMALL = {
    "name": "small", "seed": 3,
    "filter": {"kind": "coupling-matrix", "preset": "easy-2"},
    "observation": {"kind": "pca", "n_components": 4, "num_samples": 40},
    "reward": {"goal": {"kind": "goal"}, "direction": {"kind": "direction", "weight": 10.0}},
    "agent": {"kind": "td3", "hidden_dims": [8], "buffer_size": 200, "batch_size": 8, "learning_starts": 8},
    "env": {"num_envs": 2, "max_steps": 5},
    "train": {"env_steps": 20, "eval_every_episodes": 2, "eval_episodes": 1, "checkpoint_every_episodes": 2},
    "eval": {"episodes": 2, "num_envs": 2},
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished run of the small recipe, copied by each test that changes it."""
    out = tmp_path_factory.mktemp("trained") / "run"
    runner.run(recipe_from_dict(SMALL), out=out)
    return out


@pytest.fixture
def run(trained, tmp_path):
    """A copy of the trained run, interrupted before its end: LATEST names last.pt, no final.pt."""
    out = tmp_path / "run"
    shutil.copytree(trained, out)
    (out / "checkpoints" / "final.pt").unlink()
    (out / "checkpoints" / "LATEST").write_text("last.pt\n")
    info = json.loads((out / "run.json").read_text())
    info["status"] = "interrupted"
    (out / "run.json").write_text(json.dumps(info))
    return out


def _rewrite(path, change):
    state = torch.load(path, weights_only=True)
    change(state)
    torch.save(state, path)


def _command(*argv):
    return CliRunner().invoke(cli, list(argv), catch_exceptions=False)


@pytest.mark.parametrize("change, said", [
    (lambda s: s.__setitem__("fingerprint", "a string"), "fingerprint = 'a string' must be an object"),
    (lambda s: s.__setitem__("fingerprint", {}), "fingerprint.filter is missing; fingerprint.agent is missing"),
    (lambda s: s["fingerprint"].__setitem__("num_screws", "2"), "fingerprint.num_screws = '2' must be an integer"),
    (lambda s: s["fingerprint"].__setitem__("filter", {"preset": "easy-2"}), "fingerprint.filter = {'preset': "),
    (lambda s: s.__setitem__("format", 2), "format = 2 is not 1, the checkpoint format this tunekit reads"),
    (lambda s: s.__setitem__("format", True), "format = True must be an integer"),
    (lambda s: s["loop"].__setitem__("env_steps", -3), "loop.env_steps = -3 must be >= 0"),
    (lambda s: s["loop"].__setitem__("loss_sums", {"critic": 1.0}), "loop.loss_sums = {'critic': 1.0} must map names to tensors"),
    (lambda s: s.pop("agent"), "agent is missing"),
])
def test_resume_refuses_a_checkpoint_tunekit_never_wrote_naming_the_key(run, change, said):
    _rewrite(run / "checkpoints" / "last.pt", change)
    before = (run / "run.json").read_text()
    result = _command("run", "--resume", str(run))
    assert result.exit_code == 2, result.output
    assert "checkpoint" in result.output and "last.pt" in result.output and said in " ".join(result.output.split())
    assert "Traceback" not in result.output and (run / "run.json").read_text() == before


def test_resume_refuses_a_checkpoint_without_what_a_resume_needs(run):
    _rewrite(run / "checkpoints" / "last.pt", lambda s: (s.pop("loop"), s.pop("rng")))
    with pytest.raises(TunekitError, match=r"lacks 'loop', 'rng', which a resume needs"):
        runner.resume(run)


@pytest.mark.parametrize("change, said", [
    (lambda s: s.pop("agent"), "agent is missing"),
    (lambda s: s.__setitem__("fingerprint", {}), "fingerprint.filter is missing"),
    (lambda s: s["agent"]["actor"].__setitem__("0.weight", torch.zeros(3, 3)), "its agent state does not load"),
])
def test_eval_refuses_a_damaged_final_checkpoint_naming_what_is_wrong(trained, tmp_path, change, said):
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    _rewrite(run / "checkpoints" / "final.pt", change)
    result = _command("eval", str(run), "--episodes", "1")
    assert result.exit_code == 2, result.output
    assert said in " ".join(result.output.split()) and "Traceback" not in result.output


def test_a_checkpoint_reads_back_with_its_typed_fingerprint(trained):
    state = load_checkpoint(trained / "checkpoints" / "final.pt")
    assert state["fingerprint"]["filter"]["kind"] == "coupling-matrix" and state["fingerprint"]["num_screws"] == 2


def test_a_checkpoint_folder_linked_elsewhere_is_refused_before_resume_writes(run, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    shutil.move(run / "checkpoints", elsewhere)
    (run / "checkpoints").symlink_to(elsewhere)
    before = sorted(p.name for p in elsewhere.iterdir())
    result = _command("run", "--resume", str(run))
    assert result.exit_code == 2 and "checkpoint folder" in result.output and "symbolic link" in result.output
    assert sorted(p.name for p in elsewhere.iterdir()) == before


def _zip_bomb(path, declared: int):
    """A zip of one deflated record of ``declared`` zero bytes: a few KB on disk."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("archive/data.pkl", "w", force_zip64=True) as handle:
            chunk = bytes(1 << 20)
            for _ in range(declared >> 20):
                handle.write(chunk)


def test_a_zip_bomb_is_refused_from_its_declared_size_before_torch_inflates_it(tmp_path, monkeypatch):
    bomb = tmp_path / "final.pt"
    _zip_bomb(bomb, 256 << 20)
    assert bomb.stat().st_size < 1 << 20

    def never(*args, **kwargs):
        raise AssertionError("torch.load was called on a zip bomb")

    monkeypatch.setattr(torch, "load", never)
    with pytest.raises(UnsafeFileError, match=r"declares 256 MiB of records in a .* file; tunekit reads at most 16 times"):
        load_tensors(bomb, "checkpoint")


def test_a_real_checkpoint_passes_the_size_check(trained):
    assert isinstance(load_tensors(trained / "checkpoints" / "final.pt", "checkpoint"), dict)


def test_a_checkpoint_that_is_not_a_dict_is_named_as_such(tmp_path):
    torch.save([1, 2], tmp_path / "x.pt")
    with pytest.raises(TunekitError, match="not a tunekit training checkpoint .* it holds a list"):
        load_checkpoint(tmp_path / "x.pt")


def test_record_errors_are_input_errors():
    assert RecordError("x").exit_code == 2
