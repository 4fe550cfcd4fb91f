"""How the package is wired: lines of code, upward imports, cross-package private imports, packages
importing each other, the largest and the most branching function.

    python benchmarks/code_metrics.py [--root DIR] [--edges]

``--root`` is a checkout (default this one); ``--edges`` also lists every upward edge, private
import and function-level import. The layering (``LAYERS``) is defined here once;
``tests/test_layering.py`` asserts it.

A module's layer is that of the longest ``LAYERS`` prefix of its dotted name. An import from a
module of layer ``i`` of a module of layer ``j > i`` points upward. A private import is
``from tunekit.a.b import _name`` (or a module ``_b`` under ``tunekit.a``) from a module of another
top-level package than ``tunekit.a``. Imports are read with ``ast`` at every depth: module level,
inside ``if TYPE_CHECKING``, inside functions and methods.
"""

from __future__ import annotations

import argparse
import ast
from dataclasses import dataclass
from pathlib import Path

# Bottom first. A module may import its own layer and the layers below it, never one above.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("core", ("tunekit", "tunekit.errors", "tunekit.safety", "tunekit.settings", "tunekit.contracts",
              "tunekit.hookspecs", "tunekit.registry", "tunekit.plugins", "tunekit.recipe", "tunekit.runfolder",
              "tunekit.limits", "tunekit.records", "tunekit.writing")),
    # data: the data-set format and its samplers/importers, read by measured and surrogate filters
    # components: what a recipe table names. data: the data-set format and its samplers/importers,
    # read by the measured and surrogate filters; hardware: the VNA and robot backends, the bench file
    ("components", ("tunekit.filters", "tunekit.observations", "tunekit.rewards", "tunekit.data",
                    "tunekit.hardware")),
    ("env", ("tunekit.env",)),
    ("agents", ("tunekit.agents",)),
    ("transfer", ("tunekit.transfer",)),  # transfer strategies and their pieces (they train small networks)
    ("runs", ("tunekit.runs",)),  # a trained run: build, checkpoint, load, the step loop
    ("experiment", ("tunekit.experiment",)),  # training a recipe: runner, loop, summary
    ("procedures", ("tunekit.procedures",)),  # apply, production, transfer experiment, identification, tune
    ("view", ("tunekit.view",)),  # the operator's page: reads run folders, apply and production records
    ("commands", ("tunekit.commands", "tunekit.cli", "tunekit.__main__", "tunekit.testing")),
]


def layer_of(module: str) -> int:
    """Index in ``LAYERS`` of the longest prefix of ``module`` (a dotted name under tunekit)."""
    best, best_len = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    if best is None:
        raise KeyError(f"module {module!r} is in no layer of LAYERS")
    return best


@dataclass(frozen=True)
class Import:
    """One import statement's target as seen from ``module`` (line ``line``)."""

    module: str  # the importing module
    target: str  # the imported module
    names: tuple[str, ...]  # names taken from it (from-imports)
    line: int
    in_function: bool

    @property
    def where(self) -> str:
        return f"{self.module}:{self.line}"


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(root: Path, path: Path) -> list[Import]:
    """Every tunekit import of the file ``path`` (package root ``root``, the folder holding tunekit/)."""
    module = module_name(root, path)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[Import] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import):
                for alias in child.names:
                    if alias.name == "tunekit" or alias.name.startswith("tunekit."):
                        out.append(Import(module, alias.name, (), child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = module.split(".") if is_package else module.split(".")[:-1]
                    base = base[: len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                if target == "tunekit" or target.startswith("tunekit."):
                    names = tuple(a.name for a in child.names)
                    # `from tunekit.x import y` may import the submodule y: count it as importing tunekit.x.y
                    subs = [n for n in names if (root / Path(*target.split("."), n)).is_dir()
                            or (root / Path(*target.split("."), n + ".py")).is_file()]
                    for n in subs:
                        out.append(Import(module, f"{target}.{n}", (), child.lineno, in_function))
                    rest = tuple(n for n in names if n not in subs)
                    if rest or not subs:
                        out.append(Import(module, target, rest, child.lineno, in_function))
            visit(child, inner)

    visit(tree, False)
    return out


def package_of(module: str) -> str:
    """The top-level package (``tunekit.experiment``) or core module (``tunekit.recipe``) of ``module``."""
    return ".".join(module.split(".")[:2])


def is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


@dataclass
class Metrics:
    lines: int
    modules: int
    imports: list[Import]

    @property
    def upward(self) -> list[Import]:
        return [i for i in self.imports if layer_of(i.target) > layer_of(i.module)]

    @property
    def private(self) -> list[tuple[Import, str]]:
        out = []
        for i in self.imports:
            if package_of(i.target) == package_of(i.module):
                continue
            private = [n for n in i.names if is_private(n)]
            private += [p for p in i.target.split(".")[2:] if is_private(p)]
            out += [(i, n) for n in private]
        return out

    @property
    def in_functions(self) -> list[Import]:
        return [i for i in self.imports if i.in_function]

    @property
    def two_way(self) -> list[tuple[str, str]]:
        """Pairs of packages (or core modules) that import each other, at any depth: ``(a, b)``, a < b."""
        edges = {(package_of(i.module), package_of(i.target)) for i in self.imports}
        return sorted((a, b) for a, b in edges if a < b and (b, a) in edges)


_BRANCHES = (ast.If, ast.For, ast.AsyncFor, ast.While, ast.ExceptHandler, ast.IfExp, ast.Assert, ast.comprehension,
             ast.match_case)


@dataclass(frozen=True)
class FunctionSize:
    """One function: ``where`` (module:line qualname), its ``lines`` and its cyclomatic complexity."""

    where: str
    lines: int
    complexity: int


def complexity(fn: ast.AST) -> int:
    """McCabe's number of ``fn``'s own body: 1 + branches (if, loops, except, ternaries, comprehension
    clauses, match cases, asserts) + the extra operands of each ``and``/``or``; nested functions count
    on their own."""
    count, stack = 1, list(ast.iter_child_nodes(fn))
    while stack:
        node = stack.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda | ast.ClassDef):
            continue
        if isinstance(node, _BRANCHES):
            count += 1 + (len(node.ifs) if isinstance(node, ast.comprehension) else 0)
        elif isinstance(node, ast.BoolOp):
            count += len(node.values) - 1
        stack.extend(ast.iter_child_nodes(node))
    return count


def function_sizes(root: Path) -> list[FunctionSize]:
    """Every function and method under ``root/tunekit``."""
    out = []
    for path in sorted((root / "tunekit").rglob("*.py")):
        module = module_name(root, path)

        def visit(node: ast.AST, prefix: str) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    name = f"{prefix}{child.name}"
                    out.append(FunctionSize(f"{module}:{child.lineno} {name}", child.end_lineno - child.lineno + 1,
                                            complexity(child)))
                    visit(child, name + ".")
                elif isinstance(child, ast.ClassDef):
                    visit(child, f"{prefix}{child.name}.")

        visit(ast.parse(path.read_text(encoding="utf-8")), "")
    return out


def measure(root: Path) -> Metrics:
    """Metrics of the package ``root/tunekit``."""
    files = sorted((root / "tunekit").rglob("*.py"))
    lines = sum(len(f.read_text(encoding="utf-8").splitlines()) for f in files)
    imports = [i for f in files for i in imports_of(root, f)]
    return Metrics(lines, len(files), imports)


def all_function_imports(root: Path) -> int:
    """Imports of any module (tunekit's or a third party's) inside functions, over the package."""
    count = 0
    for path in sorted((root / "tunekit").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                # direct statements of this function only (nested functions are visited on their own)
                stack = list(ast.iter_child_nodes(fn))
                while stack:
                    node = stack.pop()
                    if isinstance(node, ast.Import | ast.ImportFrom):
                        count += 1
                    elif not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                        stack.extend(ast.iter_child_nodes(node))
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--edges", action="store_true", help="list the offending edges")
    args = parser.parse_args()
    m = measure(args.root)
    rows = [
        ("modules under tunekit/", m.modules),
        ("lines of package code (tunekit/**/*.py)", m.lines),
        ("tunekit import statements (all depths)", len({(i.where, i.target) for i in m.imports})),
        ("upward import edges", len(m.upward)),
        ("cross-package private-name imports", len(m.private)),
        ("tunekit imports inside functions", len(m.in_functions)),
        ("all imports inside functions (any module)", all_function_imports(args.root)),
        ("package pairs importing each other", len(m.two_way)),
    ]
    sizes = function_sizes(args.root)
    largest = max(sizes, key=lambda f: f.lines)
    knottiest = max(sizes, key=lambda f: f.complexity)
    rows += [(f"largest function, lines ({largest.where})", largest.lines),
             (f"highest cyclomatic complexity ({knottiest.where})", knottiest.complexity)]
    width = max(len(r[0]) for r in rows)
    print(f"{'metric':<{width}}  value   ({args.root})")
    for label, value in rows:
        print(f"{label:<{width}}  {value:>5}")
    if args.edges:
        print("\nupward edges (importer layer -> imported layer):")
        for i in m.upward:
            print(f"  {i.where} -> {i.target}  ({LAYERS[layer_of(i.module)][0]} -> {LAYERS[layer_of(i.target)][0]})")
        print("\npackages importing each other:")
        for a, b in m.two_way:
            print(f"  {a} <-> {b}")
        print("\nthe ten largest functions (lines, complexity):")
        for f in sorted(sizes, key=lambda f: -f.lines)[:10]:
            print(f"  {f.lines:4d} {f.complexity:4d}  {f.where}")
        print("\ncross-package private imports:")
        for i, name in m.private:
            print(f"  {i.where} -> {i.target}.{name}")
        print("\ntunekit imports inside functions:")
        for i in m.in_functions:
            print(f"  {i.where} -> {i.target}")


if __name__ == "__main__":
    main()
