"""Every code block of README.md and of the guides in docs/ runs as written.

Each fenced block carries its language. ``python`` blocks run in order, one namespace per page, in a
scratch working directory: a block written with ``>>>`` prompts is a doctest (its printed values are
compared, with ``NORMALIZE_WHITESPACE`` only), any other is executed. ``bash`` blocks are read line by
line (``\\`` continues a line, ``#`` starts a comment): every ``python -m bench ...`` command is parsed
by the command line's own parser, and every ``run`` among them is planned with ``--dry-run`` with the
example plugin installed (so a problem, method, suite or parameter that does not exist fails the
test); every other command must name a file, an extra or a tool this repository has (`_check_command`).
``toml`` blocks must parse; ``text`` blocks are output or diagrams and are not run.
"""

from __future__ import annotations

import doctest
import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from test_plugin import _bench_many, _install_example
from test_runner import REPO

from bench.cli import build_parser

GUIDES = sorted(p for p in (REPO / "docs").glob("*.md") if p.name != "results.md")  # results.md is generated
PAGES = [REPO / "README.md", *GUIDES]
LANGUAGES = {"python", "bash", "toml", "text"}
_FENCE = re.compile(r"^```(?P<lang>[^\n`]*)\n(?P<body>.*?)^```[ \t]*$", re.M | re.S)
_OPTIONS = doctest.NORMALIZE_WHITESPACE
# (where, script, its --options) of the documented script commands, filled by `_check_command`.
_SCRIPTS: list[tuple[str, str, list[str]]] = []


def blocks(page: Path) -> list[tuple[str, int, str]]:
    """``(language, first line, text)`` of each fenced block of ``page`` (MyST directives left out)."""
    text = page.read_text()
    found = []
    for match in _FENCE.finditer(text):
        lang = match["lang"].strip()
        if not lang.startswith("{"):
            found.append((lang, text.count("\n", 0, match.start()) + 2, match["body"]))
    return found


def commands(page: Path) -> list[tuple[int, list[str]]]:
    """``(line, argv)`` of each command in the ``bash`` blocks of ``page``."""
    out = []
    for lang, first, body in blocks(page):
        if lang != "bash":
            continue
        joined, start = "", first
        for k, line in enumerate(body.splitlines()):
            if not joined:
                start = first + k
            if line.rstrip().endswith("\\"):
                joined += line.rstrip()[:-1] + " "
                continue
            argv = shlex.split(joined + line, comments=True)
            joined = ""
            if argv:
                out.append((start, argv))
    return out


def _rel(page: Path) -> str:
    return str(page.relative_to(REPO))


def test_every_block_names_its_language_and_no_command_hides_in_an_indented_block():
    for page in PAGES:
        for lang, line, _ in blocks(page):
            assert lang in LANGUAGES, f"{_rel(page)}:{line}: code block language {lang!r} (one of {LANGUAGES})"
        fence = False
        for k, line in enumerate(page.read_text().splitlines(), 1):
            fence ^= line.startswith("```")
            assert fence or not re.match(r"^ {4,}(python|pip|dask) ", line), \
                f"{_rel(page)}:{k}: an indented command; put it in a ```bash block so that it is checked"


@pytest.mark.parametrize("page", [p for p in PAGES if any(b[0] == "python" for b in blocks(p))], ids=_rel)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the examples write ./lqgbench.sqlite and their files here
    namespace: dict = {"__name__": "__docs__"}
    parser, runner = doctest.DocTestParser(), doctest.DocTestRunner(optionflags=_OPTIONS)
    for lang, line, body in blocks(page):
        if lang != "python":
            continue
        name = f"{_rel(page)}:{line}"
        if ">>>" in body:
            test = parser.get_doctest(body, namespace, name, str(page), line - 1)
            failures = []
            runner.run(test, out=failures.append, clear_globs=False)
            assert not failures, "".join(failures)
            namespace.update(test.globs)  # a DocTest runs in a copy of the namespace
        else:
            exec(compile(body, name, "exec"), namespace)  # noqa: S102 - the documentation's own example


def test_toml_blocks_parse():
    for page in PAGES:
        for lang, line, body in blocks(page):
            if lang == "toml":
                assert tomllib.loads(body), f"{_rel(page)}:{line}"


def _extras() -> set[str]:
    return set(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"])


def _ci_test_command() -> list[str]:
    lines = [ln.strip() for ln in (REPO / ".ci" / "run").read_text().splitlines()]
    return shlex.split(next(ln for ln in lines if ln.startswith("python -m pytest")))


def _check_install(target: str, where: str) -> None:
    path, _, extras = target.partition("[")
    assert (REPO / path).exists(), f"{where}: pip install of {target!r}: no such path"
    for extra in filter(None, extras.rstrip("]").split(",")):
        assert extra in _extras(), f"{where}: pip install of {target!r}: no extra {extra!r} in pyproject.toml"


def _check_command(argv: list[str], where: str) -> None:
    """A command other than ``python -m bench``: it must name what this repository has."""
    while argv and re.match(r"^[A-Z_]+=", argv[0]):  # VAR=value prefixes
        argv = argv[1:]
    if argv[:3] == ["python", "-m", "pip"]:
        argv = argv[2:]
    head = argv[0]
    if head == "pip":
        assert argv[1] == "install" and "-e" in argv, f"{where}: {argv}"
        _check_install(argv[argv.index("-e") + 1], where)
    elif argv[:3] == ["python", "-m", "pytest"]:
        assert argv == _ci_test_command(), f"{where}: the test command is .ci/run's: {_ci_test_command()}"
    elif argv[:3] == ["python", "-m", "sphinx"]:
        assert (REPO / argv[argv.index("html") + 1] / "conf.py").exists(), f"{where}: no conf.py"
    elif argv[:3] == ["python", "-m", "bench.doc_tables"]:
        assert (REPO / "bench" / "doc_tables.py").exists(), f"{where}: no module bench.doc_tables"
    elif head == "python" and argv[1].endswith(".py"):
        assert (REPO / argv[1]).exists(), f"{where}: no script {argv[1]}"
        _SCRIPTS.append((where, argv[1], [a.partition("=")[0] for a in argv[2:] if a.startswith("--")]))
    elif head == "dask":
        assert "dask" in _extras() and argv[1] in ("scheduler", "worker"), f"{where}: {argv}"
    elif head == "cd":
        assert len(argv) == 2, f"{where}: {argv}"
    else:
        raise AssertionError(f"{where}: no rule checks the command {argv}; add one to tests/test_docs_code.py")


def _script_options(scripts: list[str]) -> dict[str, str]:
    """The ``--help`` text of each script, all read in one interpreter (``runpy``, ``SystemExit`` caught)."""
    code = f"""
import contextlib, io, json, runpy, sys
helps = {{}}
for script in {scripts!r}:
    out = io.StringIO()
    sys.argv = [script, "--help"]
    with contextlib.redirect_stdout(out):
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit:
            pass
    helps[script] = out.getvalue()
print(json.dumps(helps))
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def test_bash_commands_exist_and_bench_commands_parse_and_plan(tmp_path_factory):
    parser = build_parser()
    dry_runs = []
    _SCRIPTS.clear()
    for page in PAGES:
        for line, argv in commands(page):
            where = f"{_rel(page)}:{line}"
            if argv[:3] != ["python", "-m", "bench"]:
                _check_command(argv, where)
                continue
            args = argv[3:]
            try:
                parser.parse_args(args)
            except SystemExit:
                raise AssertionError(f"{where}: `{shlex.join(argv)}` does not parse") from None
            if args and args[0] == "run":
                dry_runs.append((where, [*args, "--db", "docs-example.sqlite", "--dry-run", "--quiet"]))
    assert dry_runs
    site = _install_example(tmp_path_factory.mktemp("site"))
    work = tmp_path_factory.mktemp("work")
    results = _bench_many(site, *(argv for _, argv in dry_runs), cwd=work)
    for (where, argv), (rc, _, err) in zip(dry_runs, results):
        assert rc == 0, f"{where}: `python -m bench {shlex.join(argv)}` -> {rc}: {err.strip()[-500:]}"
    assert not os.path.exists(work / "docs-example.sqlite")  # a dry run writes nothing
    helps = _script_options(sorted({script for _, script, _ in _SCRIPTS}))
    for where, script, options in _SCRIPTS:
        assert "usage:" in helps[script], f"{where}: {script} --help printed no usage"
        for option in options:
            assert re.search(rf"{re.escape(option)}\b", helps[script]), f"{where}: {script} has no option {option}"
