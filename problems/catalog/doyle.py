"""Doyle's example: an LQG regulator with arbitrarily small margins.

Numbers exactly as printed in the seed (Venkataraman & Seiler, Section III-A): the
continuous-time plant of Doyle (1978), ``xdot = [[1, 1], [0, 1]] x + [0; 1] u + [1; 1] w``,
``y = [1 0] x + v``, sampled with a zero-order hold at ``Ts = 0.1`` s (w held like u), and
rounded by the seed to four decimals.
"""

from problems.problem import ContinuousOrigin, Problem

ENTRY = Problem(
    name="doyle",
    title="Doyle's example (1978): unstable double pole, LQG margins near zero",
    A=[[1.1052, 0.1105], [0.0, 1.1052]],
    B=[[0.0053], [0.1052]],
    Bw=[[0.1105], [0.1052]],
    C=[[1.0, 0.0]],
    Q=[[1e3, 1e3], [1e3, 1e3]],
    R=[[1.0]],
    W=[[1e3]],
    V=[[1.0]],
    Ts=0.1,
    citation=(
        "H. K. Venkataraman and P. J. Seiler, 'Recovering Robustness in Model-Free Reinforcement "
        "Learning', Section III-A; continuous plant from J. C. Doyle, 'Guaranteed margins for LQG "
        "regulators', IEEE TAC 23(4):756-757, 1978."
    ),
    origin=ContinuousOrigin(
        A=[[1.0, 1.0], [0.0, 1.0]],
        B=[[0.0], [1.0]],
        Bw=[[1.0], [1.0]],
        C=[[1.0, 0.0]],
        method="zoh",
        note="Doyle (1978) with sigma = 1000 in Q and W; the seed prints the ZOH samples rounded to 4 decimals.",
    ),
    reference={
        "source": "seed, Section III-A and III-B",
        "K": [[9.5193, 10.2579]],
        "L": [[1.1297], [1.0012]],
        "J_lqg": 1.373e5,
        "gain_margins": [0.9802, 1.0007],
        "phase_margin_deg": 0.070,
        "m_d": 1.0007,
        "theta_lqg": [-0.1095, -0.0491, -21.02, 23.21],
        "theta_rl": [-0.0346, -0.0687, -20.3441, 22.83],
        "J_rl": 1.488e5,
        "rl_gain_margins": [0.9633, 1.0109],
        "rl_phase_margin_deg": 0.331,
        "rl_m_d": 1.009,
        # theta_rl as printed, scored by bench.score (not published): the printed J_rl and phase
        # margin do not follow from the printed digits (docs/problems.md, tests/test_scoring.py).
        "theta_rl_scored": {"J": 161652.3, "J_ratio": 1.177226, "m_d": 1.010428,
                            "gain_margins": [0.963170, 1.013820], "phase_margin_deg": 0.6030},
    },
    notes="Data as printed in the seed; no choices made here.",
    # The seed's policy form and search box H (Section III), shared by every policy search, and the
    # seed's step size for its Algorithm 1.
    settings={
        "*": {"parametrisation": "companion", "order": 2,
              "box_low": (-0.2, -0.2, -40.0, 0.0), "box_high": (0.0, 0.0, 0.0, 40.0)},
        "rl-search": {"step": 1e-6},
    },
)
