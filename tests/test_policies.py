"""Policy parametrisations: the seed's forms, numpy/casadi agreement, batches, bad input."""

import casadi as ca
import numpy as np
import pytest

import problems
from bench.kernel.errors import InvalidDataError, UnknownNameError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import exact_cost
from bench.toolkit.policies import (
    block_companion,
    companion,
    controllable,
    default_order,
    full,
    make,
    search_form,
)


def test_doyle_theta_lqg_costs_within_0p1_percent_of_lqg():
    # The seed prints theta_LQG to 4 significant digits, so the cost can only match to ~1e-4.
    p = problems.get("doyle")
    K = make("companion", 2).controller(p.reference["theta_lqg"], p.Ts)
    assert exact_cost(p, K) / lqg_solution(p).cost == pytest.approx(1.0, abs=1e-3)


def test_seed_forms_exactly():
    AK, BK, CK = companion(2).matrices([1, 2, 3, 4])
    np.testing.assert_array_equal(AK, [[0, 1], [1, 2]])
    np.testing.assert_array_equal(BK, [[1], [0]])
    np.testing.assert_array_equal(CK, [[3, 4]])
    AK, BK, CK = controllable(3).matrices([1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(AK, [[0, 1, 0], [0, 0, 1], [1, 2, 3]])
    np.testing.assert_array_equal(BK, [[0], [0], [1]])
    np.testing.assert_array_equal(CK, [[4, 5, 6]])


@pytest.mark.parametrize("par", [companion(3), controllable(4), block_companion(2, 2, 3), full(3, 2, 4)])
def test_numpy_batch_and_casadi_agree(par):
    rng = np.random.default_rng(1)
    theta = rng.normal(size=(5, par.n_theta))
    batch = par.matrices_batch(theta)
    sym = ca.SX.sym("t", par.n_theta)
    f = ca.Function("f", [sym], list(par.matrices(sym)))
    for i in range(5):
        single = par.matrices(theta[i])
        casadi_vals = [np.array(v) for v in f(theta[i])]
        for b, s, c in zip(batch, single, casadi_vals):
            np.testing.assert_array_equal(b[i], s)
            np.testing.assert_array_equal(c, s)
    assert [m.shape for m in single] == [s for s in par.sizes]


def test_block_companion_siso_is_companion():
    a, b = block_companion(3, 1, 1), companion(3)
    theta = np.arange(6.0)
    for x, y in zip(a.matrices(theta), b.matrices(theta)):
        np.testing.assert_array_equal(x, y)


def test_block_companion_sizes():
    par = make("block-companion", order=4, n_inputs=3, n_outputs=2)
    assert par.n_theta == 2 * 2 * 2 + 3 * 4
    K = par.controller(np.ones(par.n_theta), dt=0.1)
    assert (K.order, K.n_inputs, K.n_outputs) == (4, 3, 2)


def test_bad_input_names_the_field():
    with pytest.raises(InvalidDataError, match="theta"):
        companion(2).controller([1, 2, 3], 0.1)
    with pytest.raises(InvalidDataError, match="order"):
        make("companion", 0)
    with pytest.raises(InvalidDataError, match="order"):
        make("block-companion", 3, 2, 2)
    with pytest.raises(InvalidDataError, match="parametrisation"):
        make("controllable", 2, n_inputs=2)
    with pytest.raises(UnknownNameError):
        make("nope", 2)


def test_full_form_lists_every_entry_row_major_and_is_zero_at_zero():
    k, m, p = 3, 2, 4
    par = full(k, m, p)
    assert par.n_theta == k * k + k * p + m * k
    theta = np.arange(1.0, par.n_theta + 1)
    AK, BK, CK = par.matrices(theta)
    np.testing.assert_array_equal(AK.ravel(), theta[:k * k])
    np.testing.assert_array_equal(BK.ravel(), theta[k * k:k * k + k * p])
    np.testing.assert_array_equal(CK.ravel(), theta[k * k + k * p:])
    assert not any(np.any(x) for x in par.matrices(np.zeros(par.n_theta)))
    assert make("full", k, m, p).key == par.key


def test_default_order_rule_and_auto_form():
    assert [default_order(n) for n in (1, 4, 10, 11, 480)] == [1, 4, 10, 4, 4]
    assert search_form("auto", 0, 1, 1, 4).name == "companion-4"                 # SISO: companion, full order
    assert search_form("auto", 0, 2, 2, 4).name == "block-companion-4"           # p divides the order
    assert search_form("auto", 0, 2, 2, 5).name == "full-5"                      # it does not
    assert search_form("auto", 0, 3, 6, 40).name == "full-4"                     # low order for large plants
    assert search_form("auto", 6, 3, 2, 40).name == "block-companion-6"          # an explicit order wins
    # The seed's problems keep their own forms (their defaults name them and their order).
    for name in ("doyle", "flexible"):
        conf = problems.get(name).settings["*"]
        par = search_form(conf["parametrisation"], conf["order"], 1, 1, problems.get(name).n_states)
        assert par.name == f"{conf['parametrisation']}-{conf['order']}" and par.n_theta == len(conf["box_low"])
