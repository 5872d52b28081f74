"""The layers: imports point one way (kernel <- problems <- toolkit <- methods <- harness <- report <- CLI),
never from inside a function, and importing a lower layer loads nothing above it (docs/architecture.md)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import bench
from bench.report import document

REPO = Path(__file__).resolve().parent.parent
PROJECT = ("bench", "methods", "problems")
SOURCES = ("bench", "methods", "problems", "examples", "benchmarks")

#: Layer of each module prefix (longest prefix wins); a module may import its own layer and below.
LAYERS: dict[str, int] = {
    "bench": 0,  # the package itself: re-exports the kernel's public names (and `bench.LAZY`'s, on access)
    "bench.kernel": 0,
    "problems": 1,
    "bench.toolkit": 2,
    "methods": 3,
    "bench.harness": 4,
    "bench.gym_env": 4,
    "bench.report": 5,
    "bench.cli": 6,
    "bench.doc_tables": 6,  # the documentation's own tables: they name methods, which the report never does
    "bench.__main__": 6,
}


def layer(module: str) -> int:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[best]


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def project_imports(node: ast.AST) -> list[tuple[int, str]]:
    """``(line, module)`` of each import of a project module directly under ``node``'s statements."""
    if isinstance(node, ast.Import):
        return [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] in PROJECT]
    if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] in PROJECT:
        # `from bench.report import tables` imports bench.report.tables
        return [(node.lineno, f"{node.module}.{a.name}" if node.module in ("bench", "bench.kernel",
                 "bench.toolkit", "bench.harness", "bench.report") and a.name[0].islower() and
                 (REPO / node.module.replace(".", "/") / f"{a.name}.py").exists() else node.module)
                for a in node.names]
    return []


def source_files(*dirs: str) -> list[Path]:
    return sorted(p for d in dirs for p in (REPO / d).rglob("*.py") if ".venv" not in p.parts)


def test_no_function_local_project_imports():
    offenders = []
    for path in source_files(*SOURCES):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    for line, mod in project_imports(node):
                        offenders.append(f"{path.relative_to(REPO)}:{line} imports {mod} inside {fn.name}()")
    assert not offenders, "\n".join(offenders)


def test_imports_point_down_the_layers():
    offenders = []
    for path in source_files("bench", "methods", "problems"):
        me = module_name(path)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            for line, mod in project_imports(node):
                if layer(mod) > layer(me):
                    offenders.append(f"{me} (layer {layer(me)}) imports {mod} (layer {layer(mod)}) at line {line}")
    assert not offenders, "\n".join(offenders)


def test_the_layer_map_knows_every_module():
    # A new subpackage must be placed in a layer on purpose, not fall back to `bench`'s.
    top = {p.name for p in (REPO / "bench").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert top == {"kernel", "toolkit", "harness", "report"}
    loose = {p.stem for p in (REPO / "bench").glob("*.py")}
    assert loose == {"__init__", "__main__", "cli", "doc_tables", "gym_env"}


def _loaded_after(code: str) -> list[str]:
    script = code + "\nimport sys, json\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _above(loaded: list[str], prefixes: tuple[str, ...]) -> list[str]:
    return [m for m in loaded if any(m == p or m.startswith(p + ".") for p in prefixes)]


def test_kernel_loads_nothing_above_it():
    kernel = sorted(p.stem for p in (REPO / "bench" / "kernel").glob("*.py") if p.stem != "__init__")
    loaded = _loaded_after("import bench\n" + "\n".join(f"import bench.kernel.{m}" for m in kernel))
    assert _above(loaded, ("bench.toolkit", "bench.harness", "bench.report", "bench.cli", "methods",
                           "problems")) == []


def test_problems_load_no_method_harness_or_report():
    loaded = _loaded_after("import problems\nproblems.names()\nproblems.get('doyle')")
    assert _above(loaded, ("bench.toolkit", "bench.harness", "bench.report", "bench.cli", "methods")) == []


def test_methods_load_no_harness_or_report():
    loaded = _loaded_after("import methods\nmethods.names()")
    assert _above(loaded, ("bench.harness", "bench.report", "bench.cli")) == []


def test_report_sections_are_declared_not_registered():
    # The report's sections are a tuple in one place; importing a module never appends to a list.

    assert isinstance(document.SECTIONS, tuple) and len(document.SECTIONS) == 5
    for path in source_files("bench/report"):
        text = path.read_text(encoding="utf-8")
        assert "SECTIONS.append" not in text and "importlib" not in text, path.name


def test_import_bench_loads_no_toolkit_and_no_cvxpy():
    loaded = _loaded_after("import bench\nbench.GeneralizedPlant, bench.Controller, bench.score")
    assert _above(loaded, ("bench.toolkit", "bench.harness", "bench.report", "bench.cli", "methods", "problems",
                           "cvxpy", "clarabel", "casadi")) == []


def test_the_gymnasium_module_loads_no_optimiser():
    # `import bench.gym_env` stays light: the kernel imports scipy.optimize in the functions that run an
    # optimiser, and registration poses no problem (tests/test_gym_env.py checks that part).
    loaded = _loaded_after("import bench.gym_env")
    assert _above(loaded, ("scipy.optimize", "cvxpy", "casadi", "methods", "bench.harness")) == []


def test_lazy_names_resolve_only_on_access():
    # bench.LAZY is the one place where layer 0 names a higher module: each entry is a toolkit module
    # (never the harness, report or CLI) that defines the name, loaded when the name is first used.
    assert bench.LAZY and all(layer(mod) == LAYERS["bench.toolkit"] for mod in bench.LAZY.values())
    for name, mod in bench.LAZY.items():
        loaded = _loaded_after(f"import bench\nimport sys\nassert 'cvxpy' not in sys.modules\nbench.{name}")
        assert mod in loaded and "cvxpy" in loaded
        assert _above(loaded, ("bench.harness", "bench.report", "bench.cli", "methods")) == []
        assert name in dir(bench) and name in bench.__all__


def test_the_lazy_table_is_the_only_dynamic_import_in_the_lower_layers():
    # importlib in layers 0-2 only where it is declared: the registry's discovery and bench.LAZY's façade.
    allowed = {"bench", "bench.kernel.registry"}
    users = {module_name(p) for p in source_files("bench", "methods", "problems")
             if "import_module" in p.read_text(encoding="utf-8") and layer(module_name(p)) <= LAYERS["bench.toolkit"]}
    assert users <= allowed, users - allowed
