"""Resource limits, declared once: how much a recipe, a file or a network may ask for.

Each limit is checked before anything is allocated, so a hostile or mistyped input is refused in
a clear error that names its key or file (and the limit) instead of exhausting memory or disk.
Every limit sits well above what a real run needs; the deepest, longest or largest value in the
shipped recipes and data is named beside it.
"""

from __future__ import annotations

# -- recipes ---------------------------------------------------------------------------------------

#: bytes of one recipe file (the largest shipped recipe has 2.3 KB)
MAX_RECIPE_BYTES = 4 << 20
#: files an ``extends`` chain may pass through beyond the recipe itself (the deepest shipped one has 2)
MAX_EXTENDS = 32
#: nesting a recipe may have, tables and arrays (the deepest shipped one has 4)
MAX_DEPTH = 32
#: items of any one list in a recipe (``eval.unit_seeds``, ``transfer.pairs``; the longest shipped list has 6)
MAX_LIST_ITEMS = 4096

# -- networks (every MLP a recipe declares: agent.hidden_dims, actor_hidden_dims, transfer.inverse.hidden) -----

#: hidden layers of one network (the shipped recipes use 2)
MAX_HIDDEN_LAYERS = 16
#: units of one hidden layer (the shipped recipes use at most 600)
MAX_LAYER_WIDTH = 4096
#: weights between the hidden layers of one network, sum of width[i] * width[i + 1] (the paper's 300 x 600: 180,000)
MAX_HIDDEN_WEIGHTS = 1 << 24

# -- budgets -----------------------------------------------------------------------------------------

#: training env steps of one run (the paper trains for about 10^5; 10^10 is days on a GPU)
MAX_ENV_STEPS = 10**10
#: training episodes of one run, and the period of tests and checkpoints
MAX_EPISODES = 10**9
#: test episodes of one evaluation (the protocol uses 100)
MAX_EVAL_EPISODES = 10**6
#: unit seeds are 31-bit (``tunekit.env.seeding.unit_seeds``): held-out units below 2**30, training units above
UNIT_SEED_LIMIT = 1 << 31

# -- files tunekit reads back --------------------------------------------------------------------------

#: bytes of a JSON record (run.json, summary.json, study.json, eval-*.json; a run's are a few KB)
MAX_JSON_BYTES = 64 << 20
#: a ``.pt`` record's declared uncompressed size may exceed its file size by at most this factor
#: (torch.save stores its records uncompressed: a real file expands by 1.0; a zip bomb by 1000 and more)
MAX_RECORD_EXPANSION = 16
#: declared uncompressed bytes of one ``.pt`` record (checkpoints with a 10^6-transition replay: about 0.5 GB)
MAX_RECORD_BYTES = 32 << 30
#: frequency points of one sweep (the largest VNA sweeps hold 100,001 points; the presets 201-731)
MAX_SWEEP_POINTS = 100_001
#: characters of one line of a CSV or Touchstone file (a 100,001-point wide CSV row is about 8 MB)
MAX_LINE_CHARS = 16 << 20


def describe_bytes(count: float) -> str:
    """``'1.5 GiB'``, ``'12 KiB'``: a byte count for a message."""
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if abs(count) >= size:
            return f"{count / size:.3g} {unit}"
    return f"{int(count)} bytes"
