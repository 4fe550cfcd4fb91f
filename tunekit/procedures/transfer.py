"""``tunekit transfer RECIPE``: move a trained policy to a new unit with few measurements there.

The procedure (Wang & Ou 2022, section 3.4 and Fig. 5; each step is recorded in ``summary.json``):

1. **Source.** Open the source run folder (``[transfer].source``): its resolved recipe, the trained
   agent (``checkpoints/final.pt``, else the latest), the observation's stored fit, and the pairs
   recorded during training (``pairs.h5``, data-set format).
2. **Inverse model** g (``tunekit.transfer.inverse``): fitted on those pairs (or loaded with
   ``[transfer.inverse].load``); its held-out error is reported.
3. **Target.** The new unit: the source's filter type (or the recipe's own ``[filter]``, which
   must have the same screws), unit ``[transfer.target].unit_seed``, seen through the screw
   transform of ``[transfer.target]`` (``tunekit.transfer.targets``).
4. **Learning phase**, for each k of ``[transfer].pairs``: place the new unit's screws at k
   uniformly random positions (seeded by the recipe's ``seed``; the k = 50 placements are the
   first 50 of the k = 1000 ones), measure, predict the old-equivalent positions with g and fit
   the strategy's mapping on the k pairs.
5. **Transferring phase**: the old policy acts on the new unit through g and the mapping
   (``tunekit.transfer.policy``), evaluated with the shared protocol
   (``tunekit.env.evaluation``): ``[transfer].episodes`` seeded starts (``test_seed``),
   at most ``max_steps`` steps each, success when the spec holds.
6. **Baselines** with the same budget: the old policy as is (``none``), the old agent trained
   on for k steps of the new unit (``fine-tune``), and a policy trained with domain randomisation
   over units, as is (``randomized``).
7. **Output**: a run folder with ``summary.json`` (a row per mapping), ``metrics.jsonl`` (one
   ``transfer`` row per mapping with the per-episode steps), ``inverse_model.pt``,
   ``mappings.pt`` and ``plots/fig12_transfer.png`` (the paper's Fig. 12).

Steps are also quoted against an oracle on the *base* screw scale: ``ceil(max_k |T(z0)_k - z*_k| /
step_size)``, the moves a tuner that knows the unit needs from the same physical start at the
old step size; the evaluation's own oracle is in new-unit units of the transfer env's step and is
dropped.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from tunekit.contracts import ORACLE_FIELDS, EvalResult, finite_or_none
from tunekit.data.dataset import read_dataset
from tunekit.env.evaluation import evaluate
from tunekit.env.tuning_env import TuningEnv
from tunekit.errors import TunekitError
from tunekit.experiment.runner import RunResult, resolve_device, start_run
from tunekit.experiment.training import torch_threads
from tunekit.recipe import Recipe
from tunekit.runfolder import RunFolder
from tunekit.runs.loading import TrainedRun, load_trained
from tunekit.runs.loop import step_loop
from tunekit.safety import load_tensors
from tunekit.settings import EnvSettings, EvalSettings, TransferSettings
from tunekit.transfer.inverse import InverseModel, dataset_tensors, sweep_inputs
from tunekit.transfer.policy import TransferObservation, TransferredPolicy
from tunekit.transfer.recorder import PAIRS_FILE
from tunekit.transfer.strategies import NoTransfer, TransferStrategy
from tunekit.transfer.targets import TargetFilter
from tunekit.writing import save_tensors_atomic

FIGURE = "fig12_transfer.png"


def load_pairs(source: TrainedRun, pairs_file: str | None):
    """The inverse model's training pairs: ``pairs_file`` or ``<source>/pairs.h5``."""
    path = Path(pairs_file) if pairs_file else source.folder.path / PAIRS_FILE
    if not path.is_file():
        where = f"transfer.pairs_file = {str(path)!r} does not exist" if pairs_file else (
            f"the source run {str(source.folder.path)!r} saved no (screw positions -> sweep) pairs ({PAIRS_FILE})")
        raise TunekitError(
            f"{where}; the inverse model is fitted on them. Train the source with [train] record_pairs = 10000 "
            f"(the states visited during training, as the paper), or measure random states of its unit: "
            f"tunekit dataset sample {source.folder.recipe_path} --pairs 10000 --out {source.folder.path / PAIRS_FILE}"
        )
    data = read_dataset(path)
    model = source.built.filter_model
    if data.num_screws != model.num_screws:
        raise TunekitError(f"pairs file {str(path)!r} holds {data.num_screws} screws, the source policy moves "
                           f"{model.num_screws}; it belongs to another filter")
    if data.num_points != int(model.frequencies_mhz.numel()):
        raise TunekitError(f"pairs file {str(path)!r} has sweeps of {data.num_points} points, the source filter "
                           f"{int(model.frequencies_mhz.numel())}; it belongs to another filter")
    return data


# ---------------------------------------------------------------------------------------------
# the target unit
# ---------------------------------------------------------------------------------------------


def build_target(recipe: Recipe, source: TrainedRun, settings: TransferSettings, device: str) -> tuple[TargetFilter, int]:
    """The target filter model and its unit seed; another screw count or sweep is an error."""
    base = recipe.build("filter", device=device) if recipe.has("filter") else source.built.filter_model
    old = source.built.filter_model
    if base.num_screws != old.num_screws:
        raise TunekitError(
            f"the target unit has {base.num_screws} screws ({', '.join(base.screw_names)}), but the source policy was "
            f"trained on {old.num_screws} ({', '.join(old.screw_names)}): a policy moves a fixed set of screws, so the "
            "new unit must be of the same type. Drop the recipe's [filter] table to use the source's filter"
        )
    f_new, f_old = base.frequencies_mhz.cpu().double(), old.frequencies_mhz.cpu().double()
    if f_new.shape != f_old.shape or not torch.allclose(f_new, f_old, atol=1e-6, rtol=0):
        raise TunekitError(
            f"the target's sweep ({f_new.numel()} points, {float(f_new[0]):g}-{float(f_new[-1]):g} MHz) differs from the "
            f"source's ({f_old.numel()} points, {float(f_old[0]):g}-{float(f_old[-1]):g} MHz); the policy and inverse "
            "model read the source's sweep"
        )
    target = TargetFilter.from_settings(base, settings.target, noise_seed=recipe.seed)
    unit_seed = source.unit_seed if settings.target.unit_seed is None else settings.target.unit_seed
    return target, unit_seed


def placements(target: TargetFilter, count: int, seed: int) -> torch.Tensor:
    """``(count, m)`` uniform random screw positions on the new unit; nested in ``count``."""
    generator = torch.Generator(device="cpu").manual_seed(seed)
    u = torch.rand(count, target.num_screws, generator=generator, dtype=torch.float64)
    low, high = target.screw_low.cpu().double(), target.screw_high.cpu().double()
    return (low + (high - low) * u).to(target.device, target.dtype)


# ---------------------------------------------------------------------------------------------
# the procedure
# ---------------------------------------------------------------------------------------------


class TransferExperiment:
    """One transfer experiment: source, target, inverse model, then each mapping evaluated.

    Args:
        recipe: a validated recipe with a ``[transfer]`` table.
        device: torch device.
        console: rich console for progress lines (None: quiet).
    """

    def __init__(self, recipe: Recipe, device: str = "cpu", console=None):
        if "transfer" not in recipe.settings:
            raise TunekitError(f"recipe {recipe.name!r} has no [transfer] table; tunekit transfer needs one")
        self.recipe, self.device, self.console = recipe, device, console
        self.settings: TransferSettings = recipe.settings["transfer"]
        self.strategy_table = recipe.component("transfer")
        self.source = load_trained(self.settings.source, device, key="transfer.source", require_learned=True)
        self.target, self.unit_seed = build_target(recipe, self.source, self.settings, device)
        self.inverse: InverseModel | None = None
        # Read the pairs now, so that a source without them fails before a run folder exists.
        needs_pairs = self.strategy().needs_pairs
        self.pairs_data = load_pairs(self.source, self.settings.pairs_file) if needs_pairs and not self.settings.inverse.load else None
        self.mappings: dict[str, dict[str, Any]] = {}
        old = self.source.built.filter_model
        widest = float((self.target.screw_high - self.target.screw_low).max())
        self.move_scale = self.settings.max_move if self.settings.max_move is not None else widest
        self.old_low, self.old_high = old.screw_low.float(), old.screw_high.float()
        self.randomized_baseline = self.randomized() if "randomized" in self.settings.baselines else None

    def _say(self, text: str) -> None:
        if self.console is not None:
            self.console.print(f"[tunekit transfer] {text}", highlight=False)

    def strategy(self) -> TransferStrategy:
        return self.strategy_table.build(device=self.device)

    # -- learning phase --------------------------------------------------------------------------
    def fit_inverse(self) -> dict[str, Any]:
        s = self.settings.inverse
        old = self.source.built.filter_model
        if s.load:
            path = Path(s.load)
            if not path.is_file():
                raise TunekitError(f"transfer.inverse.load = {str(path)!r} does not exist")
            state = load_tensors(path, f"transfer.inverse.load = {str(path)!r}: inverse model")
            self.inverse = InverseModel.from_state_dict(state, self.device, where=f"transfer.inverse.load = {str(path)!r}")
            if self.inverse.num_screws != old.num_screws or self.inverse.num_points != int(old.frequencies_mhz.numel()):
                raise TunekitError(f"transfer.inverse.load = {str(path)!r} was fitted for {self.inverse.num_screws} screws "
                                   f"and {self.inverse.num_points} points; this source has {old.num_screws} and "
                                   f"{int(old.frequencies_mhz.numel())}")
            return {**self.inverse.report, "loaded_from": str(path)}
        data = self.pairs_data
        x, z = dataset_tensors(data, s.inputs, self.device)
        self._say(f"fitting the inverse model on {data.num_pairs} pairs ({s.inputs})")
        self.inverse = InverseModel(old.num_screws, data.num_points, old.screw_low, old.screw_high, s, self.device)
        report = self.inverse.fit(x, z, seed=self.recipe.seed)
        report["pairs_file"] = str(data.path)
        report["pairs_source"] = data.source
        self._say(f"inverse model: validation RMSE {report['validation_rmse']:.4f} screw units "
                  f"(p95 {report['validation_p95_abs']:.4f}) after {report['epochs']} epochs")
        return report

    def measure_placements(self, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(z_new, x_old)``: ``count`` placements on the new unit and their old-equivalent positions g(S11)."""
        z = placements(self.target, count, self.recipe.seed)
        units = self.target.units(torch.tensor([self.unit_seed]))
        with torch.no_grad():
            sweep = self.target.measure(z, units.expand(count))
            x = self.inverse.predict(sweep_inputs(sweep, self.inverse.inputs))
        return z, x

    # -- transferring phase ----------------------------------------------------------------------
    def target_env(self, observation, num_envs: int, step_size: float | None = None, seed: int | None = None,
                   auto_reset: bool = False):
        """A ``TuningEnv`` on the new unit (default: the transfer env, step ``move_scale``, test seed)."""
        settings = EnvSettings(num_envs=num_envs, max_steps=self.settings.max_steps,
                               step_size=step_size or self.move_scale, unit_seed=self.unit_seed,
                               randomize_units=False)  # the new unit is one unit
        return TuningEnv(self.target, observation, self.source.built.rewards, settings,
                         seed=self.settings.test_seed if seed is None else seed, auto_reset=auto_reset)

    def evaluate(self, policy: TransferredPolicy, observation) -> EvalResult:
        """The shared evaluation protocol on the new unit, plus the base-scale oracle."""
        s = self.settings
        env = self.target_env(observation, s.episodes)
        eval_settings = EvalSettings(episodes=s.episodes, max_steps=s.max_steps, seed=s.test_seed,
                                     unit_seeds=[self.unit_seed], num_envs=s.episodes, units="training")
        result = evaluate(env, policy, eval_settings)
        return self._with_base_oracle(env, result)

    def _with_base_oracle(self, env, result: EvalResult) -> EvalResult:
        """``result`` with the evaluation's own oracle (new-unit steps) replaced by the base-scale one."""
        for name in ORACLE_FIELDS:
            setattr(result, name, None)
        tuned = self.target.base.tuned_screws(env.units)
        per = result.per_episode
        if tuned is None:
            per.oracle_steps = [None] * len(per.steps)
            return result
        starts = self.target.to_base(env.start_screws).double()
        distance = (starts - tuned.double()).abs().amax(dim=1) / self.source.step_size
        oracle = torch.ceil(distance - 1e-6).clamp_min(0).to(torch.int64)
        per.oracle_steps = oracle.tolist()
        ok = [i for i, s in enumerate(per.success) if s]
        result.oracle_steps_mean = float(oracle.double().mean())
        if ok:
            ratios = torch.tensor([per.steps[i] / max(per.oracle_steps[i], 1) for i in ok], dtype=torch.float64)
            result.steps_over_oracle_mean = float(ratios.mean())
            result.steps_over_oracle_median = float(ratios.median())
        return result

    def transferred(self, strategy: TransferStrategy, agent=None, observation=None) -> TransferredPolicy:
        """The policy that acts on the new unit: ``agent`` (default the source's) through ``strategy``."""
        inverse = self.inverse if strategy.needs_pairs else None
        source_obs = observation if observation is not None else self.source.built.observation
        return TransferredPolicy(agent if agent is not None else self.source.built.agent, strategy,
                                 TransferObservation(source_obs, inverse), step_size=self.source.step_size,
                                 old_low=self.old_low, old_high=self.old_high, move_scale=self.move_scale)

    def run_policy(self, strategy: TransferStrategy, agent=None, observation=None) -> EvalResult:
        policy = self.transferred(strategy, agent, observation)
        return self.evaluate(policy, policy.observation)

    # -- baselines ---------------------------------------------------------------------------------
    def fine_tune(self, steps: int) -> tuple[Any, dict[str, Any]]:
        """The old agent trained on for ``steps`` env steps of the new unit (one env, old step size)."""
        changes = {}
        if self.settings.fine_tune_updates_per_step is not None:
            changes["updates_per_step"] = self.settings.fine_tune_updates_per_step
        agent = self.source.fresh_agent(**changes)
        if not hasattr(agent, "observe") or hasattr(agent, "train_with"):
            raise TunekitError("fine-tune needs an agent stepped by the loop (observe); this one drives its own loop")
        env = self.target_env(self.source.built.observation, 1, step_size=self.source.step_size,
                              seed=self.recipe.seed, auto_reset=True)
        counts = {"steps": 0, "episodes": 0, "successes": 0}

        def record(rewards, dones, extras, losses) -> None:
            counts["steps"] += 1
            if dones.any():
                counts["episodes"] += int(dones.sum())
                counts["successes"] += int((extras["terminated"] & dones).sum())

        step_loop(env, agent, lambda: counts["steps"] >= steps, record)
        episodes, successes = counts["episodes"], counts["successes"]
        return agent, {"steps": steps, "episodes_finished": episodes, "episodes_tuned": successes,
                       "updates_per_step": changes.get("updates_per_step")}

    def randomized(self) -> tuple[Any, Any, dict[str, Any]]:
        """The domain-randomised policy of ``randomized_source`` and its observation, checked against the target."""
        other = load_trained(self.settings.randomized_source, self.device, key="transfer.randomized_source",
                             require_learned=True)
        if not other.recipe.env.randomize_units:
            raise TunekitError(f"transfer.randomized_source = {self.settings.randomized_source!r} was trained without "
                               "[env] randomize_units = true; the randomized baseline needs a domain-randomised policy")
        if other.built.filter_model.num_screws != self.target.num_screws:
            raise TunekitError(f"transfer.randomized_source moves {other.built.filter_model.num_screws} screws, the target "
                               f"unit has {self.target.num_screws}")
        if abs(other.step_size - self.source.step_size) > 1e-12:
            raise TunekitError(f"transfer.randomized_source has step_size {other.step_size}, the source {self.source.step_size}; "
                               "compare policies of the same step size")
        summary = other.folder.read_summary()
        info = {"run": str(other.folder.path),
                "source_eval": summary.eval.model_dump(mode="json") if summary and summary.eval else {}}
        return other.built.agent, other.built.observation, info

    # -- everything ---------------------------------------------------------------------------------
    def run(self, folder: RunFolder | None = None) -> dict[str, Any]:
        started = time.monotonic()
        s = self.settings
        kind = self.strategy_table.component.name
        summary: dict[str, Any] = {
            "strategy": kind,
            "source": self._source_info(),
            "target": {"unit_seed": self.unit_seed, **self.target.describe(),
                       "filter": "recipe [filter]" if self.recipe.has("filter") else "source [filter]"},
            "protocol": {"episodes": s.episodes, "max_steps": s.max_steps, "test_seed": s.test_seed,
                         "move_scale": self.move_scale, "pairs": list(s.pairs), "budget": s.budget,
                         "placement_seed": self.recipe.seed},
        }
        uses_pairs = self.strategy().needs_pairs
        if uses_pairs:
            summary["inverse_model"] = self.fit_inverse()
            if folder is not None:
                _save(folder.inside("inverse_model.pt", "inverse model"), self.inverse.state_dict())
            z_all, x_all = self.measure_placements(max(s.pairs))
            truth = self.target.to_base(z_all)
            exact = self.unit_seed == self.source.unit_seed
            summary["inverse_model"]["on_target_placements"] = {
                **self.inverse_errors(x_all, truth),
                "exact": exact,
                "note": "error of g(S11) against the construction's base positions T(z); exact only when the target is "
                        "the source's own unit seen through T" if not exact else "error of g(S11) against T(z)",
            }
        rows = []
        if uses_pairs:
            for k in s.pairs:
                label = f"{kind}-{k}"
                strategy = self.strategy()
                fit = strategy.fit(x_all[:k], z_all[:k], seed=self.recipe.seed)
                self._say(f"{label}: mapping fitted; evaluating {s.episodes} episodes of at most {s.max_steps} steps")
                result = self.run_policy(strategy)
                self.mappings[label] = strategy.state_dict()
                rows.append(self._row(label, kind, k, result, fit=fit))
        else:
            rows.append(self._row(kind, kind, 0, self.run_policy(self.strategy())))
        for baseline in s.baselines:
            if baseline == "none" and kind == "none":
                continue
            if baseline == "none":
                rows.append(self._row("none", "none", 0, self.run_policy(NoTransfer())))
            elif baseline == "fine-tune":
                for k in s.pairs:
                    self._say(f"fine-tune-{k}: training the old agent {k} steps on the new unit")
                    try:
                        agent, info = self.fine_tune(k)
                        result = self.run_policy(NoTransfer(), agent=agent)
                        rows.append(self._row(f"fine-tune-{k}", "fine-tune", k, result, fit=info))
                    except TunekitError as exc:
                        rows.append({"mapping": f"fine-tune-{k}", "strategy": "fine-tune", "pairs": k, "error": str(exc)})
            elif baseline == "randomized":
                agent, observation, info = self.randomized_baseline
                result = self.run_policy(NoTransfer(), agent=agent, observation=observation)
                rows.append(self._row("randomized", "randomized", 0, result, fit=info))
        summary["results"] = {row["mapping"]: row for row in rows}
        summary["table"] = [{k: row.get(k) for k in ("mapping", "strategy", "pairs", "success_rate", "successes",
                                                      "mean_steps", "median_steps", "steps_over_oracle_mean")}
                            for row in rows]
        summary["seconds"] = round(time.monotonic() - started, 3)
        if folder is not None:
            if self.mappings:
                _save(folder.inside("mappings.pt", "transfer mappings"), self.mappings)
            for row in rows:
                folder.log({"type": "transfer", **{k: v for k, v in row.items() if k != "fit"}})
            try:
                from tunekit.transfer.plots import plot_fig12

                summary["plots"] = [plot_fig12(rows, s.max_steps, folder.inside(f"plots/{FIGURE}", "plot")).name]
            except Exception as exc:  # a plot must never cost a finished run its summary
                summary["plots_error"] = f"{type(exc).__name__}: {exc}"
        for row in rows:
            row.pop("steps", None)
            row.pop("success", None)
        return summary

    @torch.no_grad()
    def inverse_errors(self, predicted: torch.Tensor, truth: torch.Tensor) -> dict[str, Any]:
        error = predicted.double() - truth.double().to(predicted.device)
        return {"rmse": float(error.pow(2).mean().sqrt()), "rmse_per_screw": error.pow(2).mean(dim=0).sqrt().tolist(),
                "p95_abs": float(torch.quantile(error.abs().flatten(), 0.95)), "placements": int(error.shape[0])}

    def _source_info(self) -> dict[str, Any]:
        src = self.source
        summary = src.folder.read_summary()
        source_eval = summary.eval.model_dump(mode="json") if summary and summary.eval else {}
        return {
            "run": str(src.folder.path), "checkpoint": src.checkpoint.name, "recipe": src.recipe.name,
            "agent": src.recipe.component("agent").component.name, "unit_seed": src.unit_seed,
            "step_size": src.step_size, "randomize_units": src.recipe.env.randomize_units,
            "eval": {k: source_eval.get(k) for k in ("success_rate", "mean_steps", "episodes", "max_steps")},
        }

    def _row(self, label: str, strategy: str, pairs: int, result: EvalResult, fit: dict | None = None) -> dict[str, Any]:
        per = result.per_episode
        row = {
            "mapping": label, "strategy": strategy, "pairs": pairs,
            "success_rate": result.success_rate, "successes": result.successes, "episodes": result.episodes,
            "mean_steps": finite_or_none(result.steps_mean), "median_steps": finite_or_none(result.steps_median),
            "p90_steps": finite_or_none(result.steps_p90), "mean_steps_all": result.steps_all_mean,
            "final_return_loss_db_mean": result.final_return_loss_db_mean,
            "limit_hits_mean": result.limit_hits_mean, "clipped_moves": result.invalid_actions,
            "oracle_steps_mean": result.oracle_steps_mean,
            "steps_over_oracle_mean": result.steps_over_oracle_mean,
            "steps_over_oracle_median": result.steps_over_oracle_median,
            "steps": per.steps, "success": per.success,
        }
        if fit is not None:
            row["fit"] = fit
        steps = "-" if row["mean_steps"] is None else f"{row['mean_steps']:.1f}"
        self._say(f"{label}: {row['successes']}/{row['episodes']} tuned, mean steps {steps}")
        return row


def _save(path: Path, state: Any) -> None:
    save_tensors_atomic(path, state)


def run_transfer(recipe: Recipe, out: str | Path | None = None, runs_root: str | Path = "runs",
                 device: str | None = None, console=None) -> RunResult:
    """Run the transfer procedure of ``recipe`` (``tunekit.procedures.transfer``) into a new run folder."""
    device = resolve_device(device or recipe.device)
    with torch_threads(getattr(recipe.train, "torch_threads", None)):
        torch.manual_seed(recipe.seed)
        experiment = TransferExperiment(recipe, device=device, console=console)  # bad input fails before a folder exists
        folder = RunFolder.create(recipe.name, root=runs_root, out=out)
        start_run(folder, recipe, device)
        with folder.recording():
            summary = experiment.run(folder)
            folder.write_summary(summary)
        return RunResult(folder, summary)
