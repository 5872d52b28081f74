"""What a cell that is not ok says: the verdict of a method's error in ``solver_status``, ``cannot`` for a
skipped cell, and the failure summary's count per verdict; the LMI route refusing an SDP it cannot fit."""

from __future__ import annotations

import pytest

import methods
import problems
from bench.harness.runner import failure_status
from bench.kernel.errors import CANNOT, INFEASIBLE, SOLVER_FAILED, MethodError
from bench.report.tables import failure_summary, failure_verdict
from bench.toolkit import lmi
from bench.toolkit.hinf import hinf_synthesis
from problems.compleib import hinf_plant


def test_method_error_carries_one_of_the_three_verdicts():
    assert MethodError("x").verdict is None
    assert MethodError("x", verdict=INFEASIBLE).verdict == "infeasible"
    with pytest.raises(ValueError, match="verdict"):
        MethodError("x", verdict="gave up")


def test_failure_status_names_the_verdict_and_counts_an_unclassified_error_as_the_solvers():
    assert failure_status(MethodError("no", verdict=INFEASIBLE), "MethodError") == "infeasible (raised MethodError)"
    assert failure_status(MethodError("no", verdict=CANNOT), "MethodError") == "cannot (raised MethodError)"
    assert failure_status(ValueError("boom"), "ValueError") == "solver failed (raised ValueError)"


def test_failure_summary_counts_the_verdicts_apart():
    rows = [{"method": "m", "status": "failed", "solver_status": "infeasible (raised MethodError)", "error": "a"},
            {"method": "m", "status": "failed", "solver_status": "solver failed (raised MethodError)", "error": "b"},
            {"method": "m", "status": "failed", "solver_status": "raised MethodError", "error": "b"},  # an old row
            {"method": "m", "status": "timeout", "solver_status": "timed out", "error": "c"},
            {"method": "m", "status": "ok", "solver_status": "optimal"}]
    assert [failure_verdict(r) for r in rows[:4]] == ["infeasible", "solver failed", "solver failed", "timed out"]
    lines = failure_summary(rows)
    assert lines[0] == "  m: 4 rows (1 infeasible, 2 solver failed, 1 timed out)"


def test_a_skipped_cell_says_cannot(tmp_path):
    from bench.harness.runner import Cell, resolve, run_cell

    m = methods.get("h2hinf-lmi")
    row = run_cell(Cell("CM1", "h2hinf-lmi", resolve(m, "CM1", {}), 0))
    assert row["status"] == "skipped" and row["solver_status"].startswith("cannot")
    assert "youla-frontier" in row["error"]


def test_lmi_route_refuses_an_sdp_it_cannot_fit_before_allocating():
    # COMPleib CM3 (order 120): the H-infinity SDP's cone of size 4n + nw + nz = 605 would need about
    # 8 (605 * 606 / 2)^2 bytes = 251 GB; Clarabel tried to allocate 110 GB and aborted the process.
    P = hinf_plant("CM3")
    assert lmi.sdp_bytes(lmi.hinf_cone_sizes(P)) > 100 * 2**30
    with pytest.raises(MethodError, match="GiB") as err:
        hinf_synthesis(P, "current", solver="lmi")
    assert err.value.verdict == CANNOT
    assert lmi.lmi_size_reason(hinf_plant("AC4"), "H-infinity") is None


def test_hinf_lmi_is_ok_where_its_lmi_cross_check_fails():
    # AC4: Clarabel has failed on its SDP in LQG-balanced coordinates; the Riccati route answers, and a
    # failure of the cross-check never fails the cell.
    m = methods.get("hinf-lmi")
    s = m.synthesize(problems.get("AC4"), {"weight": 0.01}, 0)
    assert s.info["route"] in ("riccati", "lmi") and set(s.info["routes"]) == {"riccati", "lmi"}
    assert s.info["gamma"] == pytest.approx(0.5791, rel=1e-3)
