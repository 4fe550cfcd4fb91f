"""The ``tunekit`` command line: a thin layer over the Python API.

Exit codes: 0 success, 2 invalid input (recipe, arguments, plugins), 1 failure during a run,
130 interrupted.
"""

from __future__ import annotations

import json
import sys

import click
from rich.markup import escape
from rich.table import Table

from tunekit.errors import TunekitError
from tunekit.commands.shared import (console, err_console, error_text, load_command_recipe, loaded_plugins,  # noqa: F401
                                     print_summary)
from tunekit.commands.view import view_options  # click options only: light for --help
from tunekit.safety import redact_text


KIND_ALIASES = {"filters": "filter", "observations": "observation", "rewards": "reward", "agents": "agent",
                "transfers": "transfer", "backends": "hardware", "filter-model": "filter", "reward-term": "reward"}
"""Other names ``tunekit list`` accepts for a kind (besides the kinds themselves)."""





# Built-in commands defined outside this module, imported when used: name -> "module:attribute".
# A new built-in command is one line here; its module imports torch only inside the command body
# (tests/test_cli_fast.py checks that `tunekit NAME --help` does not import torch).
BUILTIN_COMMANDS = {
    "apply": "tunekit.commands.bench:apply_command",
    "bench": "tunekit.commands.bench:bench_group",
    "dataset": "tunekit.commands.data:dataset",
    "diagnose": "tunekit.commands.diagnose:diagnose_command",
    "eval": "tunekit.experiment.commands:eval_command",
    "identify": "tunekit.commands.identify:identify_command",
    "new-plugin": "tunekit.commands.new_plugin:new_plugin",
    "response": "tunekit.commands.response:response_command",
    "schema": "tunekit.commands.schema:schema",
    "surrogate": "tunekit.commands.data:surrogate",
    "transfer": "tunekit.commands.transfer:transfer",
    "view": "tunekit.commands.view:view_command",
}


class TunekitGroup(click.Group):
    """Loads built-in commands when used, plugin commands (hook ``register_commands``) when asked
    for, and turns TunekitError into a one-paragraph message."""

    _plugin_commands_added = False

    def _add_plugin_commands(self) -> None:
        if not self._plugin_commands_added:
            self._plugin_commands_added = True
            from tunekit.plugins import get_plugins

            taken = set(self.commands) | set(BUILTIN_COMMANDS)
            plugin_group = click.Group()
            get_plugins().add_commands(plugin_group)
            for name, command in plugin_group.commands.items():
                if name in taken:
                    err_console.print(f"[yellow]warning:[/] a plugin's command {name!r} is not added: "
                                      "tunekit has a command of that name", highlight=False)
                else:
                    self.add_command(command, name)

    def list_commands(self, ctx):
        self._add_plugin_commands()
        return sorted(set(self.commands) | set(BUILTIN_COMMANDS))

    def get_command(self, ctx, name):
        if name not in self.commands and name in BUILTIN_COMMANDS:
            import importlib

            module, attribute = BUILTIN_COMMANDS[name].split(":")
            self.add_command(getattr(importlib.import_module(module), attribute), name)
        if name not in self.commands:
            self._add_plugin_commands()
        return self.commands.get(name)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except TunekitError as exc:
            err_console.print(f"[bold red]error:[/] {error_text(exc)}", highlight=False, soft_wrap=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            _exit_130_on_second_interrupt()
            err_console.print("[bold yellow]interrupted.[/]")
            ctx.exit(130)


def _exit_130_on_second_interrupt() -> None:
    """From the first Ctrl-C on, a second one ends the process at once with 130, not Python's -2 (SIGINT)."""
    import os
    import signal

    def _second(signum, frame):
        os._exit(130)

    try:
        signal.signal(signal.SIGINT, _second)
    except ValueError:  # not the main thread (embedded use): nothing to install
        pass


@click.group(cls=TunekitGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tunekit")
def cli():
    """tunekit: train agents that tune microwave cavity filters."""


@cli.command()
@click.argument("recipe", type=click.Path(dir_okay=False))
@click.argument("overrides", nargs=-1)
@click.option("--device", help="torch device to build on (default the recipe's, or cpu where it is absent)")
@click.option("--no-build", is_flag=True, help="check the tables only (keys, types, ranges, kinds, how parameters fit "
              "together); skip building the components, which imports torch, and so the checks only building "
              "makes (a filter design that misses its own spec, screws that cannot detune it)")
def validate(recipe, overrides, device, no_build):
    """Check RECIPE (and dotted key=value OVERRIDES): the preflight of 'tunekit run', building every
    component (observation fit, env, agent networks) without training."""
    loaded = load_command_recipe(recipe, overrides)
    # --no-build skips what only building checks: the observation's fit, the env, the agent's networks
    # and a bench's instruments (all of which import torch)
    if no_build:
        pass
    elif loaded.has("hardware") and not loaded.has("filter"):
        # a bench file (tunekit apply --bench): build the bench, its VNA and robot (nothing connects), which
        # checks what the tables alone cannot (soft limits within the robot's travel, axes, screw names)
        loaded.build("hardware")
    elif not loaded.has("transfer"):  # a transfer recipe is built against its source run by 'tunekit transfer'
        from tunekit.experiment.preflight import preflight
        from tunekit.experiment.runner import resolve_device

        wanted = device or loaded.device
        try:
            wanted = resolve_device(wanted)
        except TunekitError:
            if device:
                raise
            wanted = "cpu"
        preflight(loaded, wanted)
    table = Table(title=f"recipe {loaded.name!r} is valid", show_header=True)
    table.add_column("table")
    table.add_column("kind")
    table.add_column("from")
    for path, spec in loaded.components.items():
        weight = f" (weight {spec.weight:g})" if spec.weight is not None else ""
        table.add_row(path, spec.component.name + weight, spec.component.owner)
    console.print(table)
    console.print(f"seed {loaded.seed}, device {loaded.device}"
                  + ("; components not built (--no-build)" if no_build else ""))


@cli.command()
@click.argument("recipe", required=False, type=click.Path(dir_okay=False))
@click.argument("overrides", nargs=-1)
@click.option("--out", type=click.Path(file_okay=False), help="run folder (default runs/<name>-<timestamp>)")
@click.option("--runs", "runs_root", default="runs", show_default=True, type=click.Path(file_okay=False),
              help="where new run folders go")
@click.option("--resume", "resume_dir", type=click.Path(file_okay=False), help="continue this interrupted run")
@click.option("--device", help="torch device (cpu, cuda, cuda:1); overrides the recipe's")
@view_options
def run(recipe, overrides, out, runs_root, resume_dir, device, view, view_host, view_port):
    """Train and evaluate RECIPE, writing a run folder."""
    from tunekit.commands.view import watched_by_page
    from tunekit.experiment import runner

    if resume_dir:
        if recipe or overrides:
            raise click.UsageError("--resume continues a run with its own recipe; give no RECIPE or overrides")
        loaded_plugins()
        with watched_by_page(view, view_host, view_port, err_console):
            result = runner.resume(resume_dir, device=device, console=err_console)
    else:
        if not recipe:
            raise click.UsageError("give a RECIPE file, or --resume RUN_DIR")
        loaded = load_command_recipe(recipe, overrides)
        with watched_by_page(view, view_host, view_port, err_console):
            result = runner.run(loaded, out=out, runs_root=runs_root, device=device, console=err_console)
    print_summary(result.summary, result.folder.path)


class TuneCommand(click.Command):
    """``tunekit tune RECIPE ...``, and ``tunekit tune show STUDY`` with its own arguments and help."""

    def parse_args(self, ctx, args):
        if args[:1] == ["show"]:
            ctx.meta["tunekit.tune.show"] = tune_show.make_context("tune show", args[1:], parent=ctx.parent)
            return []
        return super().parse_args(ctx, args)

    def invoke(self, ctx):
        show_ctx = ctx.meta.pop("tunekit.tune.show", None)
        if show_ctx is not None:
            with show_ctx:
                return tune_show.invoke(show_ctx)
        return super().invoke(ctx)


@cli.command(cls=TuneCommand)
@click.argument("recipe")
@click.argument("rest", nargs=-1)
@click.option("--trials", type=click.IntRange(min=1), help="trials in the study (default [tune].trials)")
@click.option("--storage", help="optuna RDB URL (default: SQLite file in the study folder)")
@click.option("--study", "study_name", help="study name (default [tune].study or the recipe name)")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="worker processes")
@click.option("--dir", "study_dir", type=click.Path(file_okay=False), help="study folder (default studies/<study>)")
@click.option("--device", help="torch device for every trial")
def tune(recipe, rest, trials, storage, study_name, workers, study_dir, device):
    """Search RECIPE's [tune] space with optuna; `tunekit tune show STUDY` prints the results.

    RECIPE may be followed by dotted key=value overrides applied to every trial.
    """
    from tunekit.procedures import tune as tuning

    loaded_plugins()
    study, folder = tuning.tune(recipe, list(rest), trials=trials, storage=storage, study=study_name,
                                workers=workers, study_dir=study_dir, device=device)
    _show_study(str(folder), storage if storage else None, study=study)


@click.command(name="show")
@click.argument("study")
@click.option("--storage", help="optuna RDB URL the study is in (default: the study folder's SQLite file)")
def tune_show(study, storage):
    """Print the best trials of STUDY (a study folder or name), write its plots and best recipe."""
    _show_study(study, storage)


def _show_study(target: str, storage: str | None, study=None) -> None:
    import optuna

    from tunekit.procedures import tune as tuning

    loaded, folder, info = tuning.load_for_show(target, storage)
    study = study or loaded
    names = tuning.objective_names(info) or [f"objective {i}" for i in range(len(study.directions))]
    states = {}
    for trial in tuning.visible_trials(study):
        states[trial.state.name.lower()] = states.get(trial.state.name.lower(), 0) + 1
    best = tuning.best_trials(study)[:10]
    table = Table(title=f"study {study.study_name!r}: " + ", ".join(f"{n} {s}" for s, n in states.items()))
    table.add_column("trial")
    for name in names:
        table.add_column(name)
    params = list(best[0].params) if best else []
    for key in params:
        table.add_column(key, overflow="fold")
    for trial in best:
        values = [f"{v:.4g}" for v in trial.values]
        table.add_row(str(trial.number), *values, *[f"{trial.params[k]:.4g}" if isinstance(trial.params[k], float)
                                                    else str(trial.params[k]) for k in params])
    console.print(table)
    failed = [t for t in study.trials if t.state == optuna.trial.TrialState.FAIL and t.user_attrs.get("error")]
    for trial in failed[:5]:
        console.print(f"[red]trial {trial.number} failed:[/] {escape(redact_text(str(trial.user_attrs['error'])))}", highlight=False)
    written = tuning.write_results(study, folder, info)
    for path in written["plots"]:
        console.print(f"plot: {path}")
    if "best_recipe" in written:
        console.print(f"best recipe: {written['best_recipe']}  (run it: tunekit run {written['best_recipe']})")


@cli.command()
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def plugins(as_json):
    """Installed plugins, their distributions, versions and components."""
    loaded = loaded_plugins()
    infos = loaded.info()
    if as_json:
        data = {
            "plugins": [
                {"name": i.name, "distribution": i.distribution, "version": i.version, "builtin": i.builtin,
                 "components": i.components}
                for i in infos
            ],
            "failures": [{"plugin": f.plugin, "distribution": f.distribution, "stage": f.where, "error": f.error}
                         for f in loaded.failures],
        }
        click.echo(json.dumps(data, indent=2))
        return
    table = Table(title="tunekit plugins")
    for column in ("plugin", "distribution", "version", "components"):
        table.add_column(column)
    for info in infos:
        parts = [f"{kind}: {', '.join(names)}" for kind, names in sorted(info.components.items())]
        table.add_row(info.name, info.distribution or "-", info.version or "-", "\n".join(parts) or "-")
    for failure in loaded.failures:
        table.add_row(failure.plugin, failure.distribution or "-", "-", f"[red]failed ({failure.where}): {failure.error}")
    console.print(table)


@cli.command(name="list")
@click.argument("kind")
@click.argument("name", required=False)
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def list_components(kind, name, as_json):
    """Components of KIND (filter, observation, reward, agent, transfer, hardware) and their parameters;
    with NAME, that one component, with the value each parameter left None takes from each preset."""
    from tunekit.errors import unknown_name_message

    from tunekit.registry import KINDS  # imports pydantic: not at the top, so that --help stays fast

    if kind not in KINDS and kind not in KIND_ALIASES:
        raise TunekitError(unknown_name_message("component kind", kind, KINDS))
    registry = loaded_plugins().registry(KIND_ALIASES.get(kind, kind))
    components = [registry.get(name)] if name is not None else list(registry)
    rows = []
    for component in components:
        params = []
        for field_name, field in component.params.model_fields.items():
            default = None if field.is_required() else field.default
            param = {"name": field_name, "type": _type_name(field.annotation), "required": field.is_required(),
                     "default": default, "description": field.description or ""}
            extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
            if isinstance(extra.get("preset_values"), dict):  # what None stands for (tunekit.filters.params)
                param["preset_values"] = extra["preset_values"]
            params.append(param)
        rows.append({"name": component.name, "owner": component.owner, "description": component.description,
                     "parameters": params})
    if as_json:
        click.echo(json.dumps(rows, indent=2, default=str))
        return
    if not rows:
        console.print(f"no {registry.label} installed")
    for row in rows:
        table = Table(title=f"{registry.label} [bold]{escape(row['name'])}[/] ({escape(row['owner'])})",
                      caption=escape(row["description"]),
                      title_justify="left", caption_justify="left")
        shown = any("preset_values" in p for p in row["parameters"])
        columns = ("parameter", "type", "default", "description") + (("presets that change it",) if name and shown else ())
        for column in columns:
            table.add_column(column, overflow="fold")
        for p in row["parameters"]:
            default = "(required)" if p["required"] else repr(p["default"])
            presets = p.get("preset_values") or {}
            if presets.get("generic") is not None:
                default += f" (the preset's; generic {presets['generic']!r})"
            elif presets:
                default += " (the preset's)"
            cells = [p["name"], p["type"], default, p["description"]]
            if len(columns) == 5:
                cells.append("\n".join(f"{label}: {value!r}" for label, value in presets.items() if label != "generic"))
            table.add_row(*(escape(cell) for cell in cells))
        console.print(table)


def _type_name(annotation) -> str:
    """A readable type: ``float | None``, ``list[float]``, ``'a' | 'b'`` (constraints dropped)."""
    import types
    import typing

    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if annotation is type(None):
        return "None"
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{', '.join('...' if a is Ellipsis else _type_name(a) for a in args)}]"
    return getattr(annotation, "__name__", str(annotation).replace("typing.", ""))


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit code."""
    code = 0
    try:
        cli.main(args=argv, prog_name="tunekit", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:  # a Ctrl-C outside a command (start-up) or while one was being reported
        code = 130
    if code == 130:
        # Python resets its own SIGINT handler to the default while it shuts down, and a Ctrl-C
        # then would end the process as -2; an ignored signal stays ignored, so the exit stays 130.
        import signal

        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        except ValueError:
            pass
    return code


if __name__ == "__main__":
    sys.exit(main())
