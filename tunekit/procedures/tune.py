"""``tunekit tune``: optuna studies over recipe fields (reward weights, hyper-parameters).

Each trial is the recipe plus dotted overrides sampled from ``[tune.space]``, validated and run
in-process by the same runner as ``tunekit run`` into its own run folder under the study folder.
Periodic test results are reported to optuna so a poor trial is pruned. The storage is an SQLite
file in the study folder by default; any optuna RDB URL (PostgreSQL) lets workers on several
processes or machines join one study. Workers send heartbeats: a trial whose worker died is
marked failed after ``grace_s`` and retried (``max_retry``) by the next worker that asks.

``trials`` is the study's budget, not each worker's: running and queued trials hold a slot, so
however many workers join, the study ends with that many trials (a run again adds only what is
missing). A trial that a race between workers creates past the budget runs nothing and is kept as
failed with the user attribute ``surplus``; results and ``tune show`` leave it out.

Study folder (``studies/<study>/`` unless ``--dir``)::

    study.db          SQLite storage (when no --storage URL)
    study.json        recipe, overrides, storage (password hidden), objectives
    trials/trial-NNNN run folders, one per trial
    plots/            history, parameter importance, Pareto front (``tunekit tune show``)
    best-recipe.toml  the best trial's recipe, ready to run
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import os
import socket
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import optuna

from pydantic import AfterValidator, Field

from tunekit.errors import RunError, TunekitError
from tunekit import events
from tunekit.records import Record, read_json_record, validate_record
from tunekit.runfolder import write_json_atomic
from tunekit.settings import Objective, ParameterRange, TuneSettings
from tunekit.recipe import Recipe, load_recipe
from tunekit.safety import SLUG_RULE, check_slug, confined, is_slug, redact_text, redact_url, url_secrets

optuna.logging.set_verbosity(optuna.logging.ERROR)  # failed trials are logged by us, in one line
# heartbeats and stale-trial retries are marked experimental in optuna; they are what we rely on
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
logger = logging.getLogger(__name__)


def _slug(value: str) -> str:
    if not is_slug(value):
        raise ValueError(f"is not a study name ({SLUG_RULE})")
    return value


class StudyInfo(Record):
    """``study.json``: what a study searches and where its trials are stored (password hidden)."""

    study: Annotated[str, AfterValidator(_slug)]
    recipe: str | None = Field(None, description="the recipe file every trial starts from")
    overrides: list[str] = []
    storage: str | None = Field(None, description="the storage URL, its password shown as ***")
    objectives: list[Objective] = []
    trials: Annotated[int, Field(ge=1)] | None = None


STUDY_FILE = "study.json"


def read_study_info(folder: Path) -> StudyInfo | None:
    """``folder/study.json`` parsed (None without one); a ``RecordError`` names the file and the bad key."""
    path = Path(folder) / STUDY_FILE
    if not path.exists():
        return None
    return read_json_record(path, StudyInfo, "study file", hint="Is it a tunekit study folder? Repair the named keys, "
                                                                 "or run the study again with tunekit tune")


@dataclass
class StudySetup:
    """Everything a worker needs to join a study (picklable, for worker processes)."""

    recipe_path: str
    overrides: list[str]
    study_dir: str
    storage_url: str
    study_name: str
    trials: int
    device: str | None = None


def summary_value(summary: dict[str, Any], metric: str) -> Any:
    """``summary[metric]`` for a dotted metric, in a nested or a flat summary (KeyError if absent)."""
    if metric in summary:
        return summary[metric]
    node: Any = summary
    for part in metric.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(metric)
        node = node[part]
    return node


def summary_keys(summary: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key, value in summary.items():
        if isinstance(value, dict):
            out += summary_keys(value, f"{prefix}{key}.")
        elif isinstance(value, int | float) and not isinstance(value, bool) or value is None:
            out.append(f"{prefix}{key}")
    return out


def suggest(trial: optuna.Trial, key: str, space: ParameterRange):
    if space.type == "categorical":
        return trial.suggest_categorical(key, space.choices)
    if space.type == "int":
        return trial.suggest_int(key, int(space.low), int(space.high), step=int(space.step or 1), log=space.log)
    return trial.suggest_float(key, float(space.low), float(space.high), step=space.step, log=space.log)


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def trial_overrides(params: dict[str, Any]) -> list[str]:
    return [f"{key}={toml_value(value)}" for key, value in params.items()]


def _sampler(settings: TuneSettings) -> optuna.samplers.BaseSampler:
    seed = settings.seed
    if settings.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if settings.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed)
    if settings.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed)
    if settings.sampler == "qmc":
        return optuna.samplers.QMCSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, multivariate=True)


def _pruner(settings: TuneSettings) -> optuna.pruners.BasePruner:
    if settings.pruner == "none" or len(settings.objectives) > 1:  # optuna prunes single-objective studies only
        return optuna.pruners.NopPruner()
    if settings.pruner == "hyperband":
        return optuna.pruners.HyperbandPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=0)


def open_storage(url: str, settings: TuneSettings) -> optuna.storages.RDBStorage:
    """An RDB storage with heartbeats; an unreachable URL is a clear error."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.storages.RDBStorage(
                url,
                engine_kwargs={"pool_pre_ping": True} if not url.startswith("sqlite") else {"connect_args": {"timeout": 30}},
                heartbeat_interval=settings.heartbeat_s,
                grace_period=settings.grace_s,
                heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=settings.max_retry),
            )
    except Exception as exc:  # sqlalchemy raises many kinds; all mean the same to the user
        raise TunekitError(
            f"cannot open the study storage {redact_url(url)!r}: {type(exc).__name__}: "
            f"{redact_text((str(exc).splitlines() or [''])[0], url_secrets(url))}. "
            "Check the URL (e.g. postgresql+psycopg2://user:password@host:5432/db, sqlite:///path/study.db), "
            "that the server is running and reachable, and that its driver is installed"
        ) from None


def open_study(setup: StudySetup, settings: TuneSettings) -> optuna.Study:
    storage = open_storage(setup.storage_url, settings)
    directions = [o.direction for o in settings.objectives]
    try:
        existing = optuna.load_study(study_name=setup.study_name, storage=storage)
    except KeyError:
        existing = None
    if existing is not None:
        have = [d.name.lower() for d in existing.directions]
        if have != directions:
            raise TunekitError(
                f"study {setup.study_name!r} already exists in {redact_url(setup.storage_url)!r} with directions "
                f"{have}, but the recipe's [tune] objectives ask for {directions}; choose another --study name "
                "or make the objectives match"
            )
    study = optuna.create_study(
        storage=storage,
        study_name=setup.study_name,
        directions=directions,
        sampler=_sampler(settings),
        pruner=_pruner(settings),
        load_if_exists=True,
    )
    metric_names = [o.metric for o in settings.objectives]
    if study.metric_names != metric_names:  # optuna-dashboard shows these instead of "Objective 0"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(metric_names)
    return study


class Objective:
    """The optuna objective: one trial = recipe + sampled overrides, run by the runner."""

    def __init__(self, setup: StudySetup, settings: TuneSettings):
        self.setup, self.settings = setup, settings

    def __call__(self, trial: optuna.Trial):
        from tunekit.experiment import runner

        if len(budget_holders(trial.study, before=trial.number)) >= self.setup.trials:
            # another worker took the last slot between our budget check and this trial's creation
            trial.set_user_attr(SURPLUS, f"the study already held its {self.setup.trials} trials")
            raise SurplusTrial(trial.number)
        params = {key: suggest(trial, key, space) for key, space in self.settings.space.items()}
        overrides = [*self.setup.overrides, *trial_overrides(params)]
        out = Path(self.setup.study_dir) / "trials" / f"trial-{trial.number:04d}"
        trial.set_user_attr("run_dir", str(out))
        trial.set_user_attr("overrides", trial_overrides(params))
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        try:
            recipe = load_recipe(self.setup.recipe_path, overrides)
            pruning = len(self.settings.objectives) == 1
            # intermediate values must improve in the study's direction: test success for a
            # maximised objective, test failure rate (1 - success) for a minimised one
            maximize = self.settings.objectives[0].direction == "maximize"

            def report(progress: int, metrics: dict[str, Any]) -> None:
                if pruning and metrics.get("success_rate") is not None:
                    success = float(metrics["success_rate"])
                    trial.report(success if maximize else 1.0 - success, step=int(progress))
                    if trial.should_prune():
                        raise events.StopRun(f"pruned by optuna at {progress} with test success {metrics['success_rate']:.2f}")

            with events.listening(report):
                result = runner.run(recipe, out=out, device=self.setup.device)
        except events.StopRun as exc:
            trial.set_user_attr("pruned", str(exc))
            raise optuna.TrialPruned(str(exc)) from None
        except Exception as exc:
            trial.set_user_attr("error", redact_text(f"{type(exc).__name__}: {exc}"))
            logger.warning("trial %d failed: %s", trial.number, redact_text(str(exc)))
            raise
        values = []
        for objective in self.settings.objectives:
            try:
                value = summary_value(result.summary, objective.metric)
            except KeyError:
                message = (f"tune objective {objective.metric!r} is not in the trial's summary.json "
                           f"({out / 'summary.json'}); numeric keys there: {', '.join(summary_keys(result.summary))}")
                trial.set_user_attr("error", redact_text(f"TunekitError: {message}"))
                raise TunekitError(message) from None
            if value is None:  # e.g. episodes_to_converge when the trial never converged
                value = math.inf if objective.direction == "minimize" else -math.inf
            values.append(float(value))
        return values[0] if len(values) == 1 else values


def _stop_on_input_errors(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    error = trial.user_attrs.get("error", "")
    if "is not in the trial's summary.json" in error:
        study.stop()


SURPLUS = "surplus"  # user attribute of a trial created past the budget by a race between workers


class SurplusTrial(Exception):
    """A trial created after the study's budget was already taken; recorded as failed and ignored."""


def _retried_numbers(trials: list[optuna.trial.FrozenTrial]) -> set[int]:
    return {n for t in trials for n in t.system_attrs.get("retry_history", [])}


def budget_holders(study: optuna.Study, before: int | None = None) -> list[optuna.trial.FrozenTrial]:
    """The trials that take a slot of the study's budget (those numbered below ``before``, if given).

    Finished, running and queued trials count; a stale trial that was queued again counts once
    (through its retry), and a surplus trial does not count.
    """
    trials = study.get_trials(deepcopy=False)
    retried = _retried_numbers(trials)
    return [t for t in trials
            if (before is None or t.number < before) and SURPLUS not in t.user_attrs
            and not (t.state == optuna.trial.TrialState.FAIL and t.number in retried)]


def visible_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The study's trials less the surplus ones a race between workers created."""
    return [t for t in study.get_trials(deepcopy=False) if SURPLUS not in t.user_attrs]


def budget_spent(study: optuna.Study, trials: int) -> bool:
    """True once the study holds ``trials`` trials, running ones included, and none is queued.

    optuna's ``MaxTrialsCallback`` counts finished trials only, so with m workers a study of n
    trials would end with up to n + m - 1 of them.
    """
    holders = budget_holders(study)
    return len(holders) >= trials and not any(t.state == optuna.trial.TrialState.WAITING for t in holders)


def work(setup: StudySetup) -> None:
    """One worker: join the study and run trials until the study holds ``setup.trials`` of them."""
    recipe = load_recipe(setup.recipe_path, setup.overrides)
    settings = recipe.settings["tune"]
    study = open_study(setup, settings)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)  # a dead worker's trial frees its slot (and is queued again)
    if budget_spent(study, setup.trials):
        logger.info("study %s already holds its %d trials; nothing to run", setup.study_name, setup.trials)
        return

    def stop_when_spent(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        if budget_spent(study, setup.trials):
            study.stop()

    objective = Objective(setup, settings)
    # a failed trial (bad sampled value, crash) is recorded with its error and the study goes on
    study.optimize(objective, n_trials=setup.trials, callbacks=[stop_when_spent, _stop_on_input_errors],
                   catch=(Exception,), gc_after_trial=True)
    for trial in study.trials:
        if "is not in the trial's summary.json" in trial.user_attrs.get("error", ""):
            raise TunekitError(trial.user_attrs["error"].split(": ", 1)[1])


def _worker_process(setup: StudySetup) -> None:
    import torch

    torch.set_num_threads(1)
    os.environ.setdefault("TUNEKIT_QUIET", "1")
    work(setup)


def tune(recipe_path: str | Path, overrides: list[str] = (), trials: int | None = None, storage: str | None = None,
         study: str | None = None, workers: int = 1, study_dir: str | Path | None = None,
         device: str | None = None) -> tuple[optuna.Study, Path]:
    """Run (or join) the study of a recipe's ``[tune]`` table; returns the study and its folder."""
    recipe = load_recipe(recipe_path, list(overrides))
    settings = recipe.settings.get("tune")
    if settings is None:
        raise TunekitError(f"recipe {str(recipe_path)!r} has no [tune] table; add objectives and a search space")
    name = check_slug(study if study is not None else settings.study or recipe.name,
                      "--study" if study is not None else "tune.study" if settings.study else "name")
    folder = Path(study_dir) if study_dir else confined("studies", name, "study folder")
    created = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    url = storage or f"sqlite:///{(folder / 'study.db').resolve()}"
    setup = StudySetup(str(recipe_path), list(overrides), str(folder), url, name, trials or settings.trials, device)
    try:
        open_study(setup, settings)  # checks reachability and directions before any worker starts
    except BaseException:
        _remove_created(folder, created)
        raise
    info = {"study": name, "recipe": str(recipe_path), "overrides": list(overrides), "storage": redact_url(url),
            "objectives": [o.model_dump() for o in settings.objectives], "trials": setup.trials}
    validate_record(info, StudyInfo, "study file", folder / STUDY_FILE)
    write_json_atomic(folder / STUDY_FILE, info)
    if workers <= 1:
        work(setup)
    else:
        context = multiprocessing.get_context("spawn")
        processes = [context.Process(target=_worker_process, args=(setup,), name=f"tunekit-worker-{i}") for i in range(workers)]
        for process in processes:
            process.start()
        for process in processes:
            process.join()
        failed = [p.name for p in processes if p.exitcode not in (0, None)]
        if failed:
            raise RunError(f"tune workers {', '.join(failed)} exited with an error; the study is kept in {folder}")
    loaded = optuna.load_study(study_name=name, storage=open_storage(url, settings))
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)  # pruned: a result, not a failure
    if not any(t.state in finished for t in loaded.trials):
        errors = sorted({t.user_attrs["error"] for t in loaded.trials if t.user_attrs.get("error")})
        raise RunError(f"study {name!r} has no completed trial ({len(loaded.trials)} tried); "
                       + (f"trials failed with: {'; '.join(e[:300] for e in errors[:3])}. " if errors else "")
                       + f"Trial folders are in {folder / 'trials'}")
    return loaded, folder


def _remove_created(folder: Path, created: list[Path]) -> None:
    """Undo a refused start: remove ``folder`` and the parents made for it, if nothing else is inside."""
    import shutil

    if folder in created:
        leftovers = [p for p in folder.iterdir() if p.name not in ("study.db", "study.db-journal")]
        if not leftovers:
            shutil.rmtree(folder, ignore_errors=True)
    for parent in created[1:]:
        try:
            parent.rmdir()
        except OSError:
            break


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------


def best_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        return []
    if len(study.directions) > 1:
        return study.best_trials
    sign = 1 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1
    return sorted(complete, key=lambda t: -sign * t.value)


def load_for_show(study: str, storage: str | None) -> tuple[optuna.Study, Path, StudyInfo | None]:
    """Open a study by folder (``studies/NAME``) or by name with ``--storage``; its ``study.json`` typed (None without one)."""
    folder = Path(study)
    if not folder.is_dir():
        folder = Path("studies") / study
    info = read_study_info(folder)
    name = info.study if info is not None else Path(study).name
    url = storage or (f"sqlite:///{(folder / 'study.db').resolve()}" if (folder / "study.db").exists() else None)
    if url is None:
        raise TunekitError(f"no study folder {str(folder)!r} with a study.db; give the study folder, or --storage URL --study NAME")
    try:
        loaded = optuna.load_study(study_name=name, storage=open_storage(url, TuneSettings.model_construct(heartbeat_s=30, grace_s=120, max_retry=0)))
    except KeyError:
        names = [s.study_name for s in optuna.get_all_study_summaries(storage=url)]
        raise TunekitError(f"storage {redact_url(url)!r} has no study {name!r}; studies there: {', '.join(names) or 'none'}") from None
    return loaded, folder, info


def objective_names(info: StudyInfo | None) -> list[str]:
    """The metric of each objective ``study.json`` lists (empty without a study file)."""
    return [objective.metric for objective in info.objectives] if info is not None else []


def write_results(study: optuna.Study, folder: Path, info: StudyInfo | None) -> dict[str, Any]:
    """Plots and the best recipe of a study; returns what was written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    plots = folder / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    written: dict[str, Any] = {"plots": []}
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    names = objective_names(info) or None
    makers = []
    if len(study.directions) == 1:
        makers.append(("history.png", lambda: ovm.plot_optimization_history(study, target_name=(names or ["objective"])[0])))
    else:
        for i, metric in enumerate(names or [f"objective {i}" for i in range(len(study.directions))]):
            makers.append((f"history-{i}.png", lambda i=i, metric=metric: ovm.plot_optimization_history(study, target=lambda t: t.values[i], target_name=metric)))
        makers.append(("pareto-front.png", lambda: ovm.plot_pareto_front(study, target_names=names)))
    if len(complete) >= 2 and len({tuple(sorted(t.params.items())) for t in complete}) >= 2:
        if len(study.directions) == 1:
            makers.append(("importance.png", lambda: ovm.plot_param_importances(study)))
        else:
            makers.append(("importance.png", lambda: ovm.plot_param_importances(study, target=lambda t: t.values[0], target_name=(names or ['objective 0'])[0])))
    import warnings

    for filename, make in makers:
        if not complete:
            break
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            axes = make()
        figure = (axes.flat[0] if hasattr(axes, "flat") else axes).get_figure()
        figure.savefig(plots / filename, dpi=110, bbox_inches="tight")
        plt.close(figure)
        written["plots"].append(str(plots / filename))
    best = best_trials(study)
    if best and info is not None and info.recipe:
        recipe: Recipe = load_recipe(info.recipe, [*info.overrides, *trial_overrides(best[0].params)])
        values = best[0].values
        header = (f"# tunekit run {folder / 'best-recipe.toml'}\n# best trial {best[0].number} of study "
                  f"{study.study_name!r}: {dict(zip(names or [], values))}\n")
        text = header + recipe.to_toml().split("\n", 1)[1]
        (folder / "best-recipe.toml").write_text(text, encoding="utf-8")
        written["best_recipe"] = str(folder / "best-recipe.toml")
    return written
