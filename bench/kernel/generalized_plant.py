"""The generalised plant of H2 / H-infinity synthesis, validated, and its closed loop with a controller.

``x+ = A x + B1 w + B2 u``, ``z = C1 x + D11 w + D12 u``, ``y = C2 x + D21 w + D22 u``: exogenous
inputs ``w``, performance outputs ``z``, control inputs ``u`` and measurements ``y``. A controller
(`bench.kernel.controller.Controller`) reads ``y`` and drives ``u``. Pure numpy: the type is data
and its interconnection, so it lives in the kernel beside `Controller`; the plants built from a
`problems.Problem` (`bench.toolkit.generalized_plant`) and the LMI synthesis (`bench.toolkit.lmi`,
`bench.toolkit.hinf`) use it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidControllerError, InvalidDataError
from bench.kernel.validation import SAMPLE_TIME, as_matrix, positive_number

#: ``I - D22 DK`` counts as singular (an ill-posed loop) above this condition number.
_ILL_POSED_COND = 1e12


@dataclass(frozen=True, eq=False)
class GeneralizedPlant:
    """A discrete-time generalised plant ``P = [[A, B1, B2], [C1, D11, D12], [C2, D21, D22]]``.

    Parameters
    ----------
    A, B1, B2, C1, C2, D11, D12, D21 : array_like
        Shapes (n, n), (n, nw), (n, nu), (nz, n), (ny, n), (nz, nw), (nz, nu), (ny, nw).
    D22 : array_like, optional
        Feedthrough (ny, nu) from the control input to the measurement; zero when omitted.
    dt : float
        Sample time, > 0.
    inputs, outputs : tuple of str, optional
        A label for each exogenous input (column of ``B1``) and each performance output (row of
        ``C1``), used by `select` and `scaled`; ``("w0", "w1", ...)`` and ``("z0", "z1", ...)``
        when omitted.

    Raises
    ------
    InvalidDataError
        Naming the field: a matrix that is not finite or whose shape disagrees with the others
        (e.g. ``D21: has 3 columns; B1 has 2``), ``dt <= 0``, or labels of the wrong number.

    Examples
    --------
    >>> from bench import GeneralizedPlant
    >>> P = GeneralizedPlant(A=[[0.5]], B1=[[1.0, 0.0]], B2=[[1.0]], C1=[[1.0], [0.0]], C2=[[1.0]],
    ...                      D11=[[0.0, 0.0], [0.0, 0.0]], D12=[[0.0], [1.0]], D21=[[0.0, 1.0]], dt=0.1)
    >>> P.sizes, P.inputs, P.D22.tolist()
    ((1, 2, 1, 2, 1), ('w0', 'w1'), [[0.0]])
    """

    A: Any
    B1: Any
    B2: Any
    C1: Any
    C2: Any
    D11: Any
    D12: Any
    D21: Any
    D22: Any = None
    dt: float = 1.0
    inputs: Any = None
    outputs: Any = None

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "A")
        n = A.shape[0]
        if A.shape[1] != n:
            raise InvalidDataError("A", f"must be square, got shape {A.shape}")
        B1, B2 = _rows(self.B1, "B1", n, "A"), _rows(self.B2, "B2", n, "A")
        C1, C2 = _cols(self.C1, "C1", n, "A"), _cols(self.C2, "C2", n, "A")
        nw, nu, nz, ny = B1.shape[1], B2.shape[1], C1.shape[0], C2.shape[0]
        D11 = _block(self.D11, "D11", (nz, "C1"), (nw, "B1"))
        D12 = _block(self.D12, "D12", (nz, "C1"), (nu, "B2"))
        D21 = _block(self.D21, "D21", (ny, "C2"), (nw, "B1"))
        D22 = _block(np.zeros((ny, nu)) if self.D22 is None else self.D22, "D22", (ny, "C2"), (nu, "B2"))
        dt = positive_number("dt", self.dt, SAMPLE_TIME)
        inputs = _labels(self.inputs, "inputs", nw, "w", "exogenous inputs (columns of B1)")
        outputs = _labels(self.outputs, "outputs", nz, "z", "performance outputs (rows of C1)")
        values = dict(A=A, B1=B1, B2=B2, C1=C1, C2=C2, D11=D11, D12=D12, D21=D21, D22=D22, dt=dt,
                      inputs=inputs, outputs=outputs)
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def sizes(self) -> tuple[int, int, int, int, int]:
        """``(n, nw, nu, nz, ny)``: states, exogenous inputs, control inputs, performance outputs, measurements."""
        return self.A.shape[0], self.B1.shape[1], self.B2.shape[1], self.C1.shape[0], self.C2.shape[0]

    def select(self, inputs: str | tuple[str, ...], outputs: str | tuple[str, ...]) -> "GeneralizedPlant":
        """The sub-plant from the exogenous inputs whose labels start with ``inputs`` to the
        performance outputs whose labels start with ``outputs`` (e.g. ``select(("w", "v"), ("zx", "zu"))``).

        Returns
        -------
        GeneralizedPlant
            Same ``A, B2, C2, D22``; the selected columns of ``B1, D11, D21`` and rows of ``C1, D11, D12``.
        """
        ins = (inputs,) if isinstance(inputs, str) else tuple(inputs)
        outs = (outputs,) if isinstance(outputs, str) else tuple(outputs)
        ci = [i for i, s in enumerate(self.inputs) if s.startswith(ins)]
        ro = [i for i, s in enumerate(self.outputs) if s.startswith(outs)]
        return dataclasses.replace(self, B1=self.B1[:, ci], C1=self.C1[ro], D11=self.D11[np.ix_(ro, ci)],
                                   D12=self.D12[ro], D21=self.D21[:, ci], inputs=tuple(self.inputs[i] for i in ci),
                                   outputs=tuple(self.outputs[i] for i in ro))

    def scaled(self, inputs: dict[str, float], outputs: dict[str, float]) -> "GeneralizedPlant":
        """Multiply exogenous input columns / performance output rows by per-prefix factors
        (the first matching prefix wins; ``""`` matches every label; unmatched labels keep 1)."""
        cin = np.array([_factor(s, inputs) for s in self.inputs])
        rout = np.array([_factor(s, outputs) for s in self.outputs])
        return dataclasses.replace(self, B1=self.B1 * cin, C1=rout[:, None] * self.C1,
                                   D11=rout[:, None] * self.D11 * cin, D12=rout[:, None] * self.D12,
                                   D21=self.D21 * cin)

    def transformed(self, T: np.ndarray) -> "GeneralizedPlant":
        """The same plant in state coordinates ``x = T x_new`` (every transfer function unchanged,
        so a controller designed for it works on the original: it sees only ``y`` and ``u``)."""
        Ti = np.linalg.inv(T)
        return dataclasses.replace(self, A=Ti @ self.A @ T, B1=Ti @ self.B1, B2=Ti @ self.B2, C1=self.C1 @ T,
                                   C2=self.C2 @ T)

    def without_feedthrough(self) -> "GeneralizedPlant":
        """The plant seen by a controller that reads ``y - D22 u``: ``D22`` set to zero (``self`` if it is).

        A controller ``K0`` designed for it is turned into one for ``y`` by
        ``K0.reading_measurement_with_feedthrough(self.D22)``; both give the same closed loop (the loop
        shift of Safonov, Limebeer & Chiang, 'Simplifying the H-infinity theory via loop-shifting',
        IJC 50(6), 1989).
        """
        return self if not np.any(self.D22) else dataclasses.replace(self, D22=None)

    def close(self, controller: Controller) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Closed-loop realisation ``(Acl, Bcl, Ccl, Dcl)`` from ``w`` to ``z`` on ``[x; x_K]``.

        With ``u = CK x_K + DK y`` and ``y = C2 x + D21 w + D22 u``, the measurement is
        ``y = E (C2 x + D22 CK x_K + D21 w)`` with ``E = (I - D22 DK)^-1``.

        Raises
        ------
        InvalidControllerError
            If the controller's sizes or sample time do not fit the plant, or ``I - D22 DK`` is
            singular (the loop is ill-posed).
        """
        K = controller
        n, _, nu, _, ny = self.sizes
        if K.n_inputs != nu:
            raise InvalidControllerError("controller.CK", f"drives {K.n_inputs} inputs; the plant has {nu} (B2)")
        if K.n_outputs != ny:
            raise InvalidControllerError("controller.BK", f"reads {K.n_outputs} measurements; the plant has {ny} (C2)")
        if not math.isclose(K.dt, self.dt, rel_tol=1e-9):
            raise InvalidControllerError("controller.dt", f"is {K.dt}, the plant samples at dt = {self.dt}")
        A, B1, B2, C1, C2 = self.A, self.B1, self.B2, self.C1, self.C2
        D11, D12, D21 = self.D11, self.D12, self.D21
        if not np.any(self.D22):
            Acl = np.block([[A + B2 @ K.DK @ C2, B2 @ K.CK], [K.BK @ C2, K.AK]])
            Bcl = np.vstack([B1 + B2 @ K.DK @ D21, K.BK @ D21])
            Ccl = np.hstack([C1 + D12 @ K.DK @ C2, D12 @ K.CK])
            return Acl, Bcl, Ccl, D11 + D12 @ K.DK @ D21
        IDD = np.eye(ny) - self.D22 @ K.DK
        if np.linalg.cond(IDD) > _ILL_POSED_COND:
            raise InvalidControllerError("controller.DK", "I - D22 DK is singular: the loop is ill-posed")
        E = np.linalg.inv(IDD)
        Yx = E @ np.hstack([C2, self.D22 @ K.CK])  # y = Yx [x; x_K] + Yw w
        Yw = E @ D21
        Ux = np.hstack([np.zeros((nu, n)), K.CK]) + K.DK @ Yx  # u = Ux [x; x_K] + Uw w
        Uw = K.DK @ Yw
        Bx = np.vstack([B2, np.zeros((K.order, nu))])
        Bz = np.vstack([np.zeros((n, ny)), K.BK])
        Acl = np.block([[A, np.zeros((n, K.order))], [np.zeros((K.order, n)), K.AK]]) + Bx @ Ux + Bz @ Yx
        Bcl = np.vstack([B1, np.zeros((K.order, B1.shape[1]))]) + Bx @ Uw + Bz @ Yw
        Ccl = np.hstack([C1, np.zeros((C1.shape[0], K.order))]) + D12 @ Ux
        return Acl, Bcl, Ccl, D11 + D12 @ Uw

    def as_slycot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
        """``(A, [B1 B2], [C1; C2], [[D11 D12]; [D21 D22]], ncon, nmeas)`` as `slycot.sb10dd` takes them."""
        B = np.hstack([self.B1, self.B2])
        C = np.vstack([self.C1, self.C2])
        D = np.block([[self.D11, self.D12], [self.D21, self.D22]])
        return self.A, B, C, D, self.B2.shape[1], self.C2.shape[0]


def _rows(value: Any, field: str, n: int, other: str) -> np.ndarray:
    M = as_matrix(value, field)
    if M.shape[0] != n:
        raise InvalidDataError(field, f"has {M.shape[0]} rows; {other} has {n}")
    return M


def _cols(value: Any, field: str, n: int, other: str) -> np.ndarray:
    M = as_matrix(value, field)
    if M.shape[1] != n:
        raise InvalidDataError(field, f"has {M.shape[1]} columns; {other} has {n}")
    return M


def _block(value: Any, field: str, rows: tuple[int, str], cols: tuple[int, str]) -> np.ndarray:
    """``value`` as a matrix with as many rows as ``rows[1]`` has rows and as many columns as ``cols[1]`` has columns."""
    (r, r_from), (c, c_from) = rows, cols
    M = as_matrix(value, field)
    if M.shape[0] != r:
        raise InvalidDataError(field, f"has {M.shape[0]} rows; {r_from} has {r}")
    if M.shape[1] != c:
        raise InvalidDataError(field, f"has {M.shape[1]} columns; {c_from} has {c}")
    return M


def _labels(value: Any, field: str, count: int, prefix: str, what: str) -> tuple[str, ...]:
    if value is None:
        return tuple(f"{prefix}{i}" for i in range(count))
    labels = (value,) if isinstance(value, str) else tuple(value)
    if len(labels) != count or not all(isinstance(s, str) for s in labels):
        raise InvalidDataError(field, f"needs {count} labels (strings), one per {what}; got {value!r}")
    return labels


def _factor(label: str, factors: dict[str, float]) -> float:
    for prefix, value in factors.items():
        if label.startswith(prefix):
            return float(value)
    return 1.0
