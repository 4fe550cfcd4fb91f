"""`tunekit tune show` reads study.json typed (StudyInfo): its objective names head the table."""

import json

import optuna
from click.testing import CliRunner


def _study(folder, info):
    folder.mkdir()
    study = optuna.create_study(study_name="typed", storage=f"sqlite:///{folder / 'study.db'}",
                                directions=["maximize", "minimize"])
    for x in (0.1, 0.7):
        trial = study.ask({"agent.lr": optuna.distributions.FloatDistribution(1e-4, 1.0)})
        study.tell(trial, [x, 1 - x])
    if info is not None:
        (folder / "study.json").write_text(json.dumps(info))


def test_show_names_the_columns_after_the_objectives_of_study_json(tmp_path):
    from tunekit.cli import cli
    from tunekit.procedures import tune as tuning

    folder = tmp_path / "study"
    _study(folder, {"study": "typed", "objectives": [{"metric": "eval.success_rate"},
                                                      {"metric": "eval.mean_steps", "direction": "minimize"}]})
    loaded, _, info = tuning.load_for_show(str(folder), None)
    assert isinstance(info, tuning.StudyInfo) and tuning.objective_names(info) == ["eval.success_rate", "eval.mean_steps"]
    result = CliRunner().invoke(cli, ["tune", "show", str(folder)], catch_exceptions=False, terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "eval.success_rate" in result.output and "eval.mean_steps" in result.output
    assert "best recipe" not in result.output  # study.json names no recipe


def test_show_without_study_json_numbers_the_objectives(tmp_path):
    from tunekit.cli import cli
    from tunekit.procedures import tune as tuning

    folder = tmp_path / "typed"  # no study.json: the folder names the study
    _study(folder, None)
    assert tuning.load_for_show(str(folder), None)[2] is None
    result = CliRunner().invoke(cli, ["tune", "show", str(folder)], catch_exceptions=False, terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "objective 0" in result.output and "objective 1" in result.output
