"""`tunekit transfer` end to end on easy-2 with a tiny trained source, and every bad input it refuses."""

import json
import re
import shutil

import pytest
import torch

from tunekit.cli import main
from tunekit.errors import RecipeError, TunekitError
from tunekit.experiment import runner
from tunekit.recipe import load_recipe
from tunekit.procedures.transfer import run_transfer
from tunekit.procedures.transfer import TransferExperiment
from tunekit.transfer.strategies import LinearMapping

SOURCE = """
name = "easy-source"
seed = 0
[filter]
kind = "coupling-matrix"
preset = "easy-2"
[observation]
kind = "pca"
n_components = 8
num_samples = 400
[agent]
kind = "ddpg"
hidden_dims = [64, 64]
actor_learning_rate = 1e-3
batch_size = 128
explore_frames = 3000
updates_per_step = 0.25
[env]
num_envs = 16
max_steps = 50
randomize_units = false
[train]
env_steps = 6000
eval_every_episodes = 100000
checkpoint_every_episodes = 100000
record_pairs = 1500
[eval]
episodes = 20
units = "training"
"""

TRANSFER = """
name = "easy-transfer"
seed = 1
[transfer]
kind = "{kind}"
source = "{source}"
pairs = [20, 60]
episodes = 30
max_steps = 50
baselines = ["none", "fine-tune"]
[transfer.target]
factors = [0.4, 1.6]
[transfer.inverse]
hidden = [64, 64]
components = 32
epochs = 40
patience = 10
"""


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A DDPG policy trained for 6000 env steps on easy-2 (a few seconds), with its pairs recorded."""
    root = tmp_path_factory.mktemp("source")
    path = root / "source.toml"
    path.write_text(SOURCE, encoding="utf-8")
    runner.run(load_recipe(path), out=root / "run")
    assert (root / "run" / "pairs.h5").is_file() and (root / "run" / "checkpoints" / "final.pt").is_file()
    return root / "run"


@pytest.fixture
def recipe(tmp_path, source):
    def _recipe(extra: str = "", kind: str = "linear", src=None):
        path = tmp_path / "transfer.toml"
        path.write_text(TRANSFER.format(kind=kind, source=src or source) + extra, encoding="utf-8")
        return path

    return _recipe


def test_transfer_fits_evaluates_and_writes_its_run_folder(recipe, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["transfer", str(recipe()), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["results"]) == {"linear-20", "linear-60", "none", "fine-tune-20", "fine-tune-60"}
    inverse = summary["inverse_model"]
    assert inverse["validation_rmse"] < 0.25 and inverse["pairs_source"] == "training"
    for row in summary["results"].values():
        assert row["episodes"] == 30 and 0 <= row["successes"] <= 30
    linear = summary["results"]["linear-60"]
    assert linear["fit"]["design_condition"] < 10 and linear["fit"]["map_condition"] < 10
    # the fitted map finds the construction: old = factors * new
    assert torch.allclose(torch.tensor(linear["fit"]["A"], dtype=torch.float64).diag(), torch.tensor([0.4, 1.6], dtype=torch.float64), atol=0.1)
    assert (out / "plots" / "fig12_transfer.png").stat().st_size > 10_000
    assert (out / "inverse_model.pt").is_file() and (out / "mappings.pt").is_file()
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert {r["mapping"] for r in rows if r["type"] == "transfer"} == set(summary["results"])
    assert json.loads((out / "run.json").read_text())["status"] == "completed"
    # the resolved recipe runs again as written
    again = load_recipe(out / "recipe.toml")
    assert again.settings["transfer"] == load_recipe(recipe()).settings["transfer"]
    assert "linear-60" in capsys.readouterr().out


def test_the_fitted_linear_mapping_tunes_as_the_exact_one_does(recipe):
    """On the scaled unit the exact mapping replays the old unit's behaviour; the fitted one must match it."""
    experiment = TransferExperiment(load_recipe(recipe(), ["transfer.episodes=40"]))
    experiment.fit_inverse()
    z, x = experiment.measure_placements(60)
    fitted, exact = LinearMapping(), LinearMapping()
    fitted.fit(x, z)
    exact.fit(experiment.target.to_base(z), z)
    with_fitted, with_exact = experiment.run_policy(fitted), experiment.run_policy(exact)
    assert abs(sum(with_fitted.per_episode.success) - sum(with_exact.per_episode.success)) <= 4
    # and it drives the screws into their limits no more often than the exact mapping does
    assert with_fitted.limit_hits_mean <= with_exact.limit_hits_mean + 0.5


def test_an_mlp_mapping_on_a_warped_noisy_individual_reusing_the_inverse_model(recipe, tmp_path):
    first = run_transfer(load_recipe(recipe(), ["transfer.pairs=[20]", "transfer.baselines=[]"]), out=tmp_path / "first")
    inverse = first.folder.path / "inverse_model.pt"
    overrides = [f"transfer.inverse.load={inverse}", "transfer.baselines=[]", "transfer.pairs=[30]",
                 "transfer.epochs=300", "transfer.target.unit_seed=5", "transfer.target.warp=0.4",
                 "transfer.target.noise_db=-50.0", "transfer.target.factors=[1.0, 1.0]"]
    summary = run_transfer(load_recipe(recipe(kind="mlp"), overrides), out=tmp_path / "mlp").summary
    assert set(summary["results"]) == {"mlp-30"}
    assert summary["inverse_model"]["loaded_from"] == str(inverse)
    assert summary["target"]["warp"] == 0.4 and summary["target"]["unit_seed"] == 5
    assert not summary["inverse_model"]["on_target_placements"]["exact"]
    assert "linear" in summary["results"]["mlp-30"]["fit"]


def test_the_randomized_baseline_runs_a_domain_randomised_policy_as_is(recipe, source, tmp_path):
    randomized = copy_without(source, tmp_path, "pairs.h5")
    overrides = [f"transfer.randomized_source={randomized}", 'transfer.baselines=["randomized"]',
                 "transfer.pairs=[20]", "transfer.episodes=10"]
    with pytest.raises(TunekitError, match="trained without \\[env\\] randomize_units = true"):
        run_transfer(load_recipe(recipe(), overrides))
    text = (randomized / "recipe.toml").read_text()
    (randomized / "recipe.toml").write_text(text.replace("randomize_units = false", "randomize_units = true"))
    summary = run_transfer(load_recipe(recipe(), overrides), out=tmp_path / "r").summary
    assert set(summary["results"]) == {"linear-20", "randomized"}
    assert summary["results"]["randomized"]["fit"]["run"] == str(randomized)


# -- bad input ------------------------------------------------------------------------------------


def copy_without(source, tmp_path, *names):
    target = tmp_path / "copy"
    shutil.copytree(source, target, ignore=shutil.ignore_patterns(*names))
    return target


def test_a_source_without_saved_pairs_says_how_to_record_them(recipe, source, tmp_path, capsys):
    bare = copy_without(source, tmp_path, "pairs.h5")
    with pytest.raises(TunekitError, match=r"saved no \(screw positions -> sweep\) pairs \(pairs.h5\).*record_pairs"):
        run_transfer(load_recipe(recipe(src=bare)), out=tmp_path / "never")
    assert not (tmp_path / "never").exists()
    # the remedy it names works
    assert main(["dataset", "sample", str(bare / "recipe.toml"), "--pairs", "300", "--out", str(bare / "pairs.h5")]) == 0
    run_transfer(load_recipe(recipe(src=bare), ["transfer.baselines=[]", "transfer.pairs=[20]", "transfer.episodes=5"]))
    # and the old policy as is needs no pairs at all
    run_transfer(load_recipe(recipe(src=copy_without(source, tmp_path / "b", "pairs.h5"), kind="none"),
                             ["transfer.baselines=[]", "transfer.episodes=5"]), out=tmp_path / "none")


def test_a_source_without_a_saved_policy_is_refused(recipe, source, tmp_path):
    with pytest.raises(TunekitError, match="holds no saved policy"):
        run_transfer(load_recipe(recipe(src=copy_without(source, tmp_path, "*.pt", "LATEST"))))
    with pytest.raises(TunekitError, match="no such run folder"):
        run_transfer(load_recipe(recipe(src=tmp_path / "nowhere")))


def test_a_target_with_another_screw_count_is_refused(recipe, tmp_path, capsys):
    path = recipe('[filter]\nkind = "coupling-matrix"\npreset = "paper-4"\n')
    assert main(["transfer", str(path), "transfer.target.factors=[1.0, 1.0, 1.0, 1.0]", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "the target unit has 4 screws (R1, R2, R3, R4), but the source policy was trained on 2 (R1, R2)" in err.replace("\n", " ")
    with pytest.raises(TunekitError, match="factors has 3 values, but the filter has 2 screws"):
        run_transfer(load_recipe(recipe(), ["transfer.target.factors=[1.0, 1.0, 1.0]"]))


def test_more_placements_than_the_budget_allows_is_a_recipe_error(recipe):
    with pytest.raises(RecipeError, match=r"transfer.*pairs \[2000\] exceed budget = 1000"):
        load_recipe(recipe(), ["transfer.pairs=[50, 2000]"])
    with pytest.raises(RecipeError, match="randomized_source"):
        load_recipe(recipe(), ['transfer.baselines=["randomized"]'])
    with pytest.raises(RecipeError, match=r"unknown key; did you mean 'pairs'\?.*Valid keys: max_condition, source"):
        load_recipe(recipe(), ["transfer.pears=[50]"])


def test_an_ill_conditioned_mapping_names_its_condition_number(recipe, tmp_path, capsys):
    assert main(["transfer", str(recipe()), "transfer.max_condition=1.5", "--out", str(tmp_path / "ill")]) == 2
    err = capsys.readouterr().err.replace("\n", " ")
    # the placements are fine (condition ~1.3); the map old = A new + b is not (gears 0.4 and 1.6: about 4)
    assert re.search(r"singular or ill-conditioned \(condition number of A [34]\.\d+ > max_condition 1.5\)", err)
    assert json.loads((tmp_path / "ill" / "run.json").read_text())["status"] == "failed"
