"""Identification of a filter unit on a bench: its screw model, Qu, fixture and dispersion, as a twin.

``tunekit identify RECIPE --bench BENCH.toml --out twin.toml`` (``tunekit.commands.identify``) runs
``identify`` (``tunekit.identification.procedure``); ``docs/identification.md`` describes the method.
"""

from tunekit.identification.procedure import (
    DeadScrewError,
    IdentificationError,
    Identification,
    IdentifySettings,
    PokePlanError,
    UnexplainedPokesError,
    fit_screw_law,
    identify,
    identify_bench,
    identify_journal,
    poke_plan,
    screw_rates,
    twin_table,
)

__all__ = ["DeadScrewError", "IdentificationError", "Identification", "IdentifySettings", "PokePlanError",
           "UnexplainedPokesError", "fit_screw_law", "identify", "identify_bench", "identify_journal", "poke_plan",
           "screw_rates", "twin_table"]
