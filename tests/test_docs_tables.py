"""The documentation's tables are what the committed results file generates, and the generator works."""

import math
import pathlib

import pytest

import bench
import problems
from bench import doc_tables
from bench.harness.store import Store
from bench.kernel.errors import UnknownNameError
from bench.kernel.lqg_solution import lqg_solution
from bench.report.document import render
from problems import compleib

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


def _cells(table, name):
    """The cells of the table line of problem ``name``."""
    line = next(ln for ln in table.splitlines() if ln.startswith(f"| `{name}` |"))
    return [c.strip() for c in line.strip("|").split("|")]


@pytest.mark.parametrize("name", ["doyle", "NN2", "AC4"])
def test_catalog_numbers_are_the_lqg_controllers_scores(name, docs_rows):
    p = problems.get(name)
    s = bench.score(p, lqg_solution(p).controller)
    cells = _cells(doc_tables.catalog_table(docs_rows, [name]), name)
    assert cells[1:3] == [f"{p.n_states} / {p.n_inputs} / {p.n_outputs}", f"{p.Ts:g} s"]
    assert math.isclose(float(cells[-2]), s.cost, rel_tol=5e-4)
    assert math.isclose(float(cells[-1]), s.m_d, rel_tol=5e-4)


def test_every_registered_problem_has_its_lqg_row(docs_rows):
    found = doc_tables.lqg_rows(docs_rows)
    assert set(problems.names()) <= set(found)
    assert all(doc_tables.fits(found[n], problems.get(n)) for n in problems.names())


def test_reference_table_renders_from_synthetic_rows():
    row = _row("doyle", "lqg", cost=137316.3, alpha=0.000652943, m_d=1.000653, alpha_loop=[0.000652943],
               gain_margin_low=0.98018, gain_margin_high=1.000653, phase_margin_deg=math.inf,
               spectral_radius=0.9968412, problem_order=2, controller={"dt": 0.1})
    lines = doc_tables.reference_table([row]).splitlines()
    assert lines[2] == ("| `doyle` | 137316 | 0.000652943 | 1.00065 | 0.000652943 | [0.9802, 1.00065] | inf "
                        "| 0.996841 |")
    assert lines[3] == "| `flexible` | no row | no row | no row | no row | no row | no row | no row |"
    assert lines[-1].startswith("*No stored `lqg` row (status ok, seed 0) for `flexible`, `two-mass-spring`")
    assert lines[-1].endswith("--problems flexible,two-mass-spring,distillation,spinning-satellite,"
                              "boeing747-lateral --methods lqg` computes them.*")


def test_a_missing_or_stale_lqg_row_is_a_marked_cell(docs_rows):
    found = doc_tables.lqg_rows(docs_rows)
    stale = dict(found["doyle"], controller=dict(found["doyle"]["controller"], dt=0.2))
    table = doc_tables.catalog_table([stale, found["NN2"]], ["doyle", "flexible", "NN2"])
    assert _cells(table, "doyle")[-2:] == ["stale row", "stale row"]
    assert _cells(table, "flexible")[-2:] == ["no row", "no row"]
    assert _cells(table, "NN2")[-2:] == [f"{found['NN2']['cost']:.4g}", f"{found['NN2']['m_d']:.4g}"]
    assert "*No stored `lqg` row (status ok, seed 0) for `flexible`; the `lqg` rows of `doyle` were" in table
    assert "--problems flexible,doyle --methods lqg` computes them" in table
    times = doc_tables.sample_time_table([found["distillation"]])
    assert _cells(times, "two-mass-spring") == ["`two-mass-spring`", "no row", "no row", "0.05 s", "no row"]
    assert _cells(times, "distillation")[1:] == ["-2.628 rad/min", "0.380 min", "0.04 min", "0.105"]


def test_fastest_pole_is_the_upper_one_of_the_fastest_pair():
    p = problems.get("spinning-satellite")
    s = doc_tables.fastest_pole(p, lqg_solution(p).controller)
    assert abs(s - (-10.041 + 10.0j)) < 1e-3  # the filter's and regulator's poles (docs/problems.md)
    p = problems.get("distillation")
    s = doc_tables.fastest_pole(p, lqg_solution(p).controller)  # a double real pole, split by rounding
    assert abs(s.real + 2.628) < 1e-3 and abs(s.imag) < 1e-6


def test_the_compleib_comparison_counts_only_the_plants_the_suite_ran(docs_rows):
    # the larger plants hold only their lqg rows (for the catalog): they are not compared
    block = doc_tables.get("compleib-reach").block(docs_rows)
    assert block.startswith(f"Plants compared: {len(compleib.small_names())}.")
