"""The seed's simplified flexible system (rigid mode 1 rad/s, flexible mode 10 rad/s).

Numbers exactly as printed in the seed (Venkataraman & Seiler, Section IV), a ZOH
discretisation at ``Ts = 0.09`` s of the continuous model of Moore, Gangsaas & Blight (1981)
as given by Anderson & Moore (2007). The seed does not print the continuous model; the one in
`ENTRY.origin` was inferred here from the printed samples (it reproduces every printed digit,
see ``tests/test_problems.py``) and is documented as such.
"""

from problems.problem import ContinuousOrigin, Problem

ENTRY = Problem(
    name="flexible",
    title="Simplified flexible system: rigid mode, lightly damped 10 rad/s mode, coloured noise",
    A=[
        [0.9139, 0.0, 0.0, 0.0823],
        [0.0, 0.6238, 0.0776, 0.0],
        [0.0, -7.7632, 0.6083, 0.0],
        [0.0, 0.0, 0.0, 0.9139],
    ],
    B=[[0.0861], [0.3762], [7.7632], [0.0]],
    Bw=[[0.0017], [0.0], [0.0], [0.0387]],
    C=[[1.0, 10.0, 0.0, 1.0]],
    Q=[[4.0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]],
    R=[[1.0]],
    W=[[1.0]],
    V=[[0.01]],
    Ts=0.09,
    citation=(
        "H. K. Venkataraman and P. J. Seiler, 'Recovering Robustness in Model-Free Reinforcement "
        "Learning', Section IV; model from J. B. Moore, D. Gangsaas and J. D. Blight, 'Performance and "
        "robustness trades in LQG regulator design', IEEE CDC 1981, via B. D. O. Anderson and "
        "J. B. Moore, 'Optimal Control: Linear Quadratic Methods', Dover 2007."
    ),
    origin=ContinuousOrigin(
        A=[[-1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0], [0.0, -100.0, -0.2, 0.0], [0.0, 0.0, 0.0, -1.0]],
        B=[[1.0], [0.0], [100.0], [0.0]],
        Bw=[[0.0], [0.0], [0.0], [0.45]],
        C=[[1.0, 10.0, 0.0, 1.0]],
        method="zoh",
        note=(
            "Inferred here from the seed's printed samples (the seed prints only the discrete model): rigid "
            "mode 1/(s+1), flexible mode 100/(s^2 + 0.2 s + 100) (zeta = 0.01), noise colouring filter "
            "0.45/(s+1). Its ZOH samples at 0.09 s round to the seed's four printed decimals."
        ),
    ),
    reference={
        "source": "seed, Section IV",
        "K": [[1.1154, 0.0, 0.0, 0.3976]],
        "L": [[0.0673], [0.0], [0.0], [0.2496]],
        "J_lqg": 0.00717,
        "m_d": 1.0091,
        "rl_cost_range": [0.0075, 0.0085],
        "rl_m_d_range": [1.0131, 1.31],
        "theta_lower": [0.0, -2.0, 0.0, -0.1, 0.0, -0.3],
        "theta_upper": [1.0, 0.0, 2.0, 0.0, 0.3, 0.0],
    },
    notes="Data as printed in the seed; no choices made here.",
    # The seed's policy form and search box H (Section III), shared by every policy search, and the
    # seed's step size for its Algorithm 1.
    settings={
        "*": {"parametrisation": "controllable", "order": 3,
              "box_low": (0.0, -2.0, 0.0, -0.1, 0.0, -0.3), "box_high": (1.0, 0.0, 2.0, 0.0, 0.3, 0.0)},
        "rl-search": {"step": 1e-2},
    },
)
