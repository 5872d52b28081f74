"""One controller type for every method: discrete-time ``z+ = AK z + BK y``, ``u = CK z + DK y``.

The default ``DK = 0`` is the seed's delayed form (``u_t`` depends on ``y_0..y_{t-1}``); ``DK != 0``
is the current form (``u_t`` also reads ``y_t``). The sign is inside the matrices (the loop at the
plant input is ``L = -K P``): LQG is ``AK = A - B F - H C``, ``BK = H``, ``CK = -F`` with the LQR
gain ``F`` and the Kalman predictor gain ``H`` (docs/conventions.md). A static output feedback is a
controller of order zero (empty ``AK``) with only ``DK``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.kernel.errors import InvalidControllerError
from bench.kernel.validation import SAMPLE_TIME, as_matrix, positive_number


@dataclass(frozen=True, eq=False)
class Controller:
    """A discrete-time LTI output-feedback controller.

    Parameters
    ----------
    AK, BK, CK : array_like
        Shapes (k, k), (k, p), (m, k) for a controller of order k with p measurements
        and m inputs. For ``k = 0`` pass empty arrays of shapes (0, 0), (0, p), (m, 0).
    DK : array_like, optional
        Feedthrough (m, p); zero (the delayed form) when omitted.
    dt : float
        Sample time; must equal the problem's ``Ts`` when scored.

    Examples
    --------
    >>> import numpy as np
    >>> from bench import Controller
    >>> K = Controller(AK=[[0.5]], BK=[[1.0]], CK=[[-2.0]], dt=0.1)
    >>> K.order, K.n_inputs, K.n_outputs
    (1, 1, 1)
    >>> Controller.from_statespace(K.to_statespace()).CK.tolist()
    [[-2.0]]
    """

    AK: Any
    BK: Any
    CK: Any
    DK: Any = None
    dt: float = 1.0

    def __post_init__(self) -> None:
        err = InvalidControllerError
        AK = _as_matrix_or_empty(self.AK, "AK")
        k = AK.shape[0]
        if AK.shape != (k, k):
            raise err("AK", f"must be square, got shape {AK.shape}")
        BK = _as_matrix_or_empty(self.BK, "BK", rows=k)
        CK = _as_matrix_or_empty(self.CK, "CK", cols=k)
        if k == 0 and (BK.shape[1] == 0 or CK.shape[0] == 0) and self.DK is None:
            raise err("DK", "a static controller (order 0) needs DK")
        p = BK.shape[1] if k > 0 else None
        m = CK.shape[0] if k > 0 else None
        if self.DK is None:
            DK = np.zeros((m, p))
            DK.setflags(write=False)
        else:
            DK = as_matrix(self.DK, "DK", rows=m, cols=p, error=err)
        if k == 0:
            BK = np.zeros((0, DK.shape[1]))
            CK = np.zeros((DK.shape[0], 0))
            for arr in (BK, CK):
                arr.setflags(write=False)
        dt = positive_number("dt", self.dt, SAMPLE_TIME, error=err)
        for name, value in dict(AK=AK, BK=BK, CK=CK, DK=DK, dt=dt).items():
            object.__setattr__(self, name, value)

    @property
    def order(self) -> int:
        """Number of controller states k."""
        return self.AK.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of plant inputs the controller drives (rows of CK)."""
        return self.DK.shape[0]

    @property
    def n_outputs(self) -> int:
        """Number of plant measurements the controller reads (columns of BK)."""
        return self.DK.shape[1]

    @property
    def is_delayed(self) -> bool:
        """True when ``DK == 0`` (the seed's delayed form)."""
        return not np.any(self.DK)

    def reading_measurement_with_feedthrough(self, D: Any) -> "Controller":
        """The same control law for a plant with feedthrough ``y = C x + D u + v``.

        ``self`` reads the shifted measurement ``y - D u`` (which it can form, since it knows ``u``).
        With ``Phi = (I + DK D)^-1`` the returned controller, reading ``y``, is
        ``AK - BK D Phi CK``, ``BK (I - D Phi DK)``, ``Phi CK``, ``Phi DK`` (the loop shift of Safonov,
        Limebeer & Chiang, 'Simplifying the H-infinity theory via loop-shifting', IJC 50(6), 1989). A
        delayed controller stays delayed (``Phi = I``, only ``AK`` changes).

        Raises
        ------
        InvalidControllerError
            If ``D`` has the wrong shape or ``I + DK D`` is singular (the shifted loop is ill-posed).
        """
        D = as_matrix(D, "D", rows=self.n_outputs, cols=self.n_inputs, error=InvalidControllerError)
        if not np.any(D):
            return self
        IDD = np.eye(self.n_inputs) + self.DK @ D
        if np.linalg.cond(IDD) > 1e12:
            raise InvalidControllerError("DK", "I + DK D is singular: the controller cannot absorb the feedthrough")
        Phi = np.linalg.inv(IDD)
        CK, DK = Phi @ self.CK, Phi @ self.DK
        return Controller(AK=self.AK - self.BK @ D @ CK, BK=self.BK - self.BK @ D @ DK, CK=CK, DK=DK, dt=self.dt)

    def to_statespace(self) -> "control.StateSpace":  # noqa: F821
        """The controller as a discrete `control.StateSpace` from ``y`` to ``u`` (``dt`` kept)."""
        import control

        return control.ss(self.AK, self.BK, self.CK, self.DK, self.dt)

    @classmethod
    def from_statespace(cls, sys: Any) -> "Controller":
        """Build from a discrete python-control `StateSpace` (or anything `control.ss` accepts)."""
        import control

        ss = control.ss(sys)
        if not ss.isdtime(strict=True):
            raise InvalidControllerError("dt", "the controller must be discrete-time (dt > 0)")
        dt = ss.dt if ss.dt is not True else 1.0
        return cls(AK=ss.A, BK=ss.B, CK=ss.C, DK=ss.D, dt=dt)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready lists ``AK, BK, CK, DK`` and ``dt``."""
        return {"AK": self.AK.tolist(), "BK": self.BK.tolist(), "CK": self.CK.tolist(),
                "DK": self.DK.tolist(), "dt": self.dt, "order": self.order}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Controller":
        """Inverse of `to_dict`."""
        k = len(data["AK"])
        m, p = np.shape(data["DK"])
        AK = np.reshape(np.array(data["AK"], dtype=float), (k, k))
        BK = np.reshape(np.array(data["BK"], dtype=float), (k, p))
        CK = np.reshape(np.array(data["CK"], dtype=float), (m, k))
        return cls(AK=AK, BK=BK, CK=CK, DK=data["DK"], dt=data["dt"])

    def __repr__(self) -> str:
        return (f"Controller(order={self.order}, inputs={self.n_inputs}, outputs={self.n_outputs}, "
                f"delayed={self.is_delayed}, dt={self.dt})")


def _as_matrix_or_empty(value: Any, field: str, *, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if value is not None else np.zeros((0, 0))
    if arr.size == 0:
        shape = arr.shape if arr.ndim == 2 else (0, 0)
        r = rows if rows is not None else shape[0]
        c = cols if cols is not None else shape[1]
        out = np.zeros((r, c) if (r == 0 or c == 0) else shape)
        out.setflags(write=False)
        return out
    return as_matrix(arr, field, rows=rows, cols=cols, error=InvalidControllerError)
