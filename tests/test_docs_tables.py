"""The documentation's tables are what the committed results file generates, and the generator works."""

import math
import pathlib

import pytest

from bench import doc_tables
from bench.harness.store import Store
from bench.kernel.errors import UnknownNameError
from bench.report.document import render

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def docs_rows():
    return Store(ROOT / doc_tables.DOCS_STORE, readonly=True).rows()


@pytest.mark.parametrize("page", doc_tables.PAGES)
def test_committed_tables_are_what_the_results_file_generates(page, docs_rows):
    text = (ROOT / page).read_text(encoding="utf-8")
    assert doc_tables.blocks(text), f"{page} has no generated table"
    stale = doc_tables.stale_blocks(text, docs_rows)
    assert not stale, f"{page}: stale generated tables {stale}; run `python -m bench.doc_tables`"


def test_every_table_is_used_and_has_rows(docs_rows):
    used = {name for page in doc_tables.PAGES
            for name, _, _ in doc_tables.blocks((ROOT / page).read_text(encoding="utf-8"))}
    assert used == set(doc_tables.TABLES)
    for name in sorted(used):
        assert "No stored rows" not in doc_tables.get(name).block(docs_rows), name


def test_committed_report_is_what_the_results_file_generates(docs_rows, tmp_path):
    # docs/results.md is `python -m bench report --db docs/data/results.sqlite --out docs/results.md`;
    # the figures are written to a scratch folder with the same name, so the links compare equal.
    expected = render(docs_rows, tmp_path / "figures")
    assert (ROOT / "docs" / "results.md").read_text(encoding="utf-8") == expected


def _row(problem, method, status="ok", **kw):
    params = kw.pop("params", {})
    row = {"problem": problem, "method": method, "status": status, "params": params, "stable": True,
           "cost_ratio": 1.5, "m_d": 1.2, "seed": 0, "command": "python -m bench run --suite quick",
           "git_rev": "0123456789abcdef", "date": "2026-12-19T00:00:00+00:00", "info": {}}
    row.update(kw)
    return row


def test_grid_table_writes_one_cell_per_problem_and_value():
    rows = [_row("doyle", "hinf-lmi", params={"weight": 0.1}, cost_ratio=1.714, m_d=1.0912),
            _row("doyle", "hinf-lmi", params={"weight": 1.0}, cost_ratio=7210.4, m_d=7.75),
            _row("flexible", "hinf-lmi", "failed", params={"weight": 0.1}, cost_ratio=math.nan, m_d=math.nan)]
    table = doc_tables.grid_table(rows, "weight", ("doyle", "flexible", "boeing747-lateral"))
    assert table.splitlines() == ["| problem | 0.1 | 1 |", "|---|---|---|",
                                  "| doyle | 1.71/1.09 | 7210/7.75 |", "| flexible | fail | — |"]


def test_fill_rewrites_only_between_the_markers_and_states_the_provenance():
    rows = [_row("doyle", "hinf-lmi", params={"weight": 0.1, "form": "delayed"})]
    text = ("intro\n<!-- generated: hinf-lmi-weights -->\nold table\n<!-- end generated -->\noutro\n")
    out = doc_tables.fill(text, rows)
    assert out.startswith("intro\n<!-- generated: hinf-lmi-weights -->\n| problem | 0.1 |")
    assert out.endswith("<!-- end generated -->\noutro\n")
    assert "*Rows: 1, from `python -m bench run --suite quick`; git revision 0123456" in out
    assert doc_tables.stale_blocks(text, rows) == ["hinf-lmi-weights"]
    assert doc_tables.stale_blocks(out, rows) == []
    assert doc_tables.fill(out, rows) == out  # idempotent


def test_unknown_or_unterminated_blocks_are_errors():
    with pytest.raises(UnknownNameError, match="nope"):
        doc_tables.fill("<!-- generated: nope -->\n<!-- end generated -->\n", [])
    with pytest.raises(ValueError, match="no '<!-- end generated -->'"):
        doc_tables.blocks("<!-- generated: hinf-lmi-weights -->\n")


def test_check_mode_reports_a_stale_page(tmp_path, docs_rows):
    for page in doc_tables.PAGES:
        (tmp_path / page).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / page).write_text((ROOT / page).read_text(encoding="utf-8"), encoding="utf-8")
    db = str(ROOT / doc_tables.DOCS_STORE)
    assert doc_tables.main(["--root", str(tmp_path), "--db", db, "--check"]) == 0
    page = tmp_path / "docs" / "rollouts.md"
    page.write_text(page.read_text(encoding="utf-8").replace("| rl-search |", "| rl-search (edited) |", 1),
                    encoding="utf-8")
    assert doc_tables.main(["--root", str(tmp_path), "--db", db, "--check"]) == 1
    assert doc_tables.main(["--root", str(tmp_path), "--db", db]) == 0  # refreshes the page
    assert doc_tables.main(["--root", str(tmp_path), "--db", db, "--check"]) == 0
