"""Print a pip constraints file pinning each direct dependency of tunekit (and its test extras) to
the lower bound in pyproject.toml: ``"optuna>=5.1,<6"`` -> ``optuna==5.1``. Used by ``.ci/lowest``."""

import re
import sys
import tomllib
from pathlib import Path

project = tomllib.loads(Path(sys.argv[1] if len(sys.argv) > 1 else "pyproject.toml").read_text())["project"]
requirements = project["dependencies"] + project["optional-dependencies"]["test"]
for requirement in requirements:
    match = re.fullmatch(r"([A-Za-z0-9_.-]+)\s*>=\s*([0-9][0-9.]*)\s*,\s*<\s*[0-9][0-9.]*", requirement)
    if match is None:
        sys.exit(f"pyproject.toml: {requirement!r} is not 'name>=lower,<upper'; every dependency is bounded")
    print(f"{match.group(1)}=={match.group(2)}")
