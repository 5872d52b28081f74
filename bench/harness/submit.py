"""Score and store a controller or policy made outside lqgbench: "bring your own agent".

`submit` scores one controller or one policy on a problem and stores it as a row of the results
store, so that it appears in ``show``, ``report``, the figures, the tables and ``export`` beside the
methods' rows; `score_files` does the same for every controller in a list of files (what
``python -m bench score`` runs). Nothing is written when anything is wrong: every file is read and
checked, and every row scored, before the rows are written in one transaction.

Rows
----
``method`` is the label (``name``), ``method_id`` the label with its parameters (``name[k=v]``),
``params`` the parameters given (``--param k=v``, recorded, never interpreted), ``access`` is
``"external"``, ``series`` one trade-off curve per label (`bench.toolkit.method.Series`; with
``split_by``, one series of trials per value of those parameters), ``solver_status`` says where the
controller came from, ``info`` holds the source (file, line) and, for a policy, the simulation
settings. The cell id is `bench.harness.runner.cell_id` of ``(problem, label, params, seed)``, so
scoring the same controller again replaces its row. In a list of files the ``k``-th controller
(counting from 0 across all files, in order, a JSONL file contributing one per line) is stored with
seed ``seed + k``.

Controllers (exact scores, `bench.score`): a `bench.Controller`, a discrete python-control
``StateSpace``, a mapping, or a file holding the matrices ``AK, BK, CK, DK`` and ``dt`` (exactly the
``controller`` record that ``bench export`` writes, so an exported row's controller scores back to
identical numbers; ``DK`` may be omitted for the delayed form ``DK = 0``), or a state-space's own
names ``A, B, C, D`` with ``dt`` (or ``Ts``):

* ``.json``: one object (a controller, or an exported row whose ``controller`` holds it), or a list of them;
* ``.jsonl``: one such object per line (``bench export --format jsonl`` output scores back as it is);
* ``.npz``: ``numpy.savez(path, AK=..., BK=..., CK=..., DK=..., dt=...)``;
* ``.mat``: MATLAB variables of those names (``scipy.io.savemat``, or in MATLAB
  ``[A, B, C, D, Ts] = ssdata(K); save k.mat A B C D Ts``).

Every controller is checked against the problem: ``AK`` square (k x k), ``BK`` k x p (one column
per measured output), ``CK`` m x k (one row per plant input), ``DK`` m x p, every entry finite,
``dt`` equal to the problem's sample time. Errors name the file (and line) and the field, on one line.

Policies (estimated scores, `bench.toolkit.estimated_margins`): any ``obs -> action`` callable, or
an object with ``initial_state(episodes)`` and ``act(y, state) -> (u, state)`` acting on a batch;
``"module:callable"`` or ``"path/to/file.py:callable"`` names one to import. It is simulated on the
problem's noisy plant: the cost with its 95% interval (``cost_ci_low``, ``cost_ci_high``), gain
margins by bisection over input gains and a delay margin, stored with ``estimated = True`` and
``bounds`` naming the values at a search cap (``>=``, ``<=``). ``spaces`` says which units the policy
works in: ``"raw"`` (the plant's ``y`` and ``u``), or ``"bounded"`` / ``"normalised"`` (those of the
Gymnasium environments, `bench.toolkit.scales.Spaces`, with the same clipping). A policy whose
loop diverges without perturbation is stored as unstable (``stable = False``, infinite cost, status
``failed``) with no margins (``nan``), never ``m_d = 1``. So is an unstable linear controller.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import scipy.io

import methods as method_registry
import problems as problem_registry
from bench.harness.provenance import collect
from bench.harness.runner import cell_id, reference_columns, score_columns
from bench.harness.store import DEFAULT_PATH, Store, to_jsonable
from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError, LqgBenchError
from bench.toolkit.estimated_margins import (
    SpacePolicy,
    as_batch_policy,
    estimate_margins,
)
from bench.toolkit.method import Series, method_id
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.scales import LIMIT, SPACE_MODES, Spaces

#: File suffixes `read_controllers` reads.
FORMATS = (".json", ".jsonl", ".npz", ".mat")
#: Simulation settings of a policy's estimated scores (keyword arguments of `estimate_margins`).
SIMULATION_DEFAULTS: dict[str, Any] = {"episodes": 32, "steps": 4000, "burn_in": 1000, "tol": 0.01,
                                       "max_gain": 10.0, "max_delay": 50}
#: The margin columns an unstable or simulated loop has no value for.
_NO_DISK = {"alpha": math.nan, "m_d": math.nan, "disk_gain_low": math.nan, "disk_gain_high": math.nan,
            "disk_phase_margin_deg": math.nan, "alpha_loop": [], "disk_margin_freq": math.nan,
            "alpha_multiloop_low": math.nan, "alpha_multiloop_high": math.nan,
            "alpha_multiloop_gap": math.nan,
            "phase_margin_deg": math.nan, "phase_margin_freq": math.nan, "gain_margin_low_freq": math.nan,
            "gain_margin_high_freq": math.nan}
_NO_MARGINS = {**_NO_DISK, "gain_margin_low": math.nan, "gain_margin_high": math.nan}
_MAT_HINT = (" (a MATLAB ss object cannot be read from a .mat file: save its matrices, "
             "[A, B, C, D, Ts] = ssdata(K); save k.mat A B C D Ts)")


# --------------------------------------------------------------------------- reading controllers
def _matrix(value: Any, where: str, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidDataError(f"{where}: {field}", "is not a numeric matrix") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.size == 0:
        return np.zeros((0, 0)) if arr.ndim != 2 else arr
    if arr.ndim != 2:
        raise InvalidDataError(f"{where}: {field}", f"must be a 2-D matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidDataError(f"{where}: {field}", "contains NaN or infinite entries")
    return arr


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def controller_from_mapping(data: Any, problem: "Problem", where: str) -> Controller:  # noqa: F821
    """A `Controller` from a mapping of its matrices, checked against ``problem`` (module docstring).

    Parameters
    ----------
    data : mapping
        ``AK, BK, CK, DK, dt`` (``DK`` optional; ``order`` checked if present), or ``A, B, C, D,
        dt`` / ``Ts``, or an exported row whose ``controller`` holds them.
    problem : problems.Problem
        Sizes and sample time to check against.
    where : str
        Where the data came from (a file, ``file:line``), prefixed to every error's field.

    Raises
    ------
    InvalidDataError
        ``"WHERE: FIELD: reason"``, one line, for a missing or malformed field, a shape that does
        not fit the problem, a non-finite entry or a sample time other than the problem's.
    """
    if not isinstance(data, Mapping):
        raise InvalidDataError(where, f"expected an object with AK, BK, CK, DK and dt, got {type(data).__name__}")
    hint = _MAT_HINT if where.lower().endswith(".mat") else ""
    if "controller" in data and not any(k in data for k in ("AK", "A")):  # a row written by `bench export`
        inner = data["controller"]
        if inner is None:
            raise InvalidDataError(f"{where}: controller", f"is null: this row has no controller "
                                                           f"(its status is {data.get('status')!r})")
        return controller_from_mapping(inner, problem, where)
    own = [k for k in ("AK", "BK", "CK", "DK") if k in data]
    plain = [k for k in ("A", "B", "C", "D") if k in data]
    if own and plain:
        raise InvalidDataError(f"{where}: {plain[0]}", f"both {own[0]} and {plain[0]} are given; use one naming "
                                                       f"(AK, BK, CK, DK or A, B, C, D)")
    if not own and not plain:
        raise InvalidDataError(f"{where}: AK", "missing: a controller needs AK, BK, CK (DK optional, zero when "
                                               "omitted) and dt, as `bench export` writes them" + hint)
    names = dict(zip(("AK", "BK", "CK", "DK"), ("AK", "BK", "CK", "DK") if own else ("A", "B", "C", "D")))
    for key in ("AK", "BK", "CK"):
        if names[key] not in data:
            raise InvalidDataError(f"{where}: {names[key]}", "missing" + hint)
    dt_keys = [k for k in ("dt", "Ts") if k in data]
    if not dt_keys:
        raise InvalidDataError(f"{where}: dt", f"missing: give the controller's sample time (problem "
                                               f"{problem.name!r} samples at Ts = {problem.Ts:g})")
    if len(dt_keys) == 2:
        raise InvalidDataError(f"{where}: Ts", "both dt and Ts are given; give one")
    m, p = problem.n_inputs, problem.n_outputs
    AK = _matrix(data[names["AK"]], where, names["AK"])
    BK = _matrix(data[names["BK"]], where, names["BK"])
    CK = _matrix(data[names["CK"]], where, names["CK"])
    DK = None if data.get(names["DK"]) is None else _matrix(data[names["DK"]], where, names["DK"])
    k = AK.shape[0] if AK.size else 0
    if AK.size and AK.shape != (k, k):
        raise InvalidDataError(f"{where}: {names['AK']}", f"must be square (k x k), got shape {AK.shape}")
    inputs, outputs = _plural(m, "plant input"), _plural(p, "measured output")
    if k == 0:
        if BK.size or CK.size:
            raise InvalidDataError(f"{where}: {names['BK'] if BK.size else names['CK']}",
                                   "must be empty when AK is (a static controller of order 0)")
        if DK is None:
            raise InvalidDataError(f"{where}: {names['DK']}", "missing: a static controller (order 0) needs DK")
    else:
        if BK.shape[0] != k:
            raise InvalidDataError(f"{where}: {names['BK']}", f"has {_plural(BK.shape[0], 'row')} but AK is {k} x {k} "
                                                              f"(BK is k x p)")
        if BK.shape[1] != p:
            raise InvalidDataError(f"{where}: {names['BK']}", f"has {_plural(BK.shape[1], 'column')} but problem "
                                                              f"{problem.name!r} has {outputs} (BK is k x p: one "
                                                              f"column per output)")
        if CK.shape[0] != m:
            raise InvalidDataError(f"{where}: {names['CK']}", f"has {_plural(CK.shape[0], 'row')} but problem "
                                                              f"{problem.name!r} has {inputs} (CK is m x k: one row "
                                                              f"per plant input)")
        if CK.shape[1] != k:
            raise InvalidDataError(f"{where}: {names['CK']}", f"has {_plural(CK.shape[1], 'column')} but AK is "
                                                              f"{k} x {k} (CK is m x k)")
    if DK is not None and DK.shape != (m, p):
        raise InvalidDataError(f"{where}: {names['DK']}", f"has shape {DK.shape} but problem {problem.name!r} needs "
                                                          f"{m} x {p} ({inputs} x {outputs})")
    if "order" in data and np.asarray(data["order"]).reshape(-1).tolist() != [k]:
        raise InvalidDataError(f"{where}: order", f"says {np.asarray(data['order']).tolist()!r} but AK is {k} x {k}")
    dt_arr = _matrix(data[dt_keys[0]], where, dt_keys[0]).reshape(-1)
    if dt_arr.size != 1 or not dt_arr[0] > 0:
        raise InvalidDataError(f"{where}: {dt_keys[0]}", f"must be one positive sample time, got {data[dt_keys[0]]!r}")
    dt = float(dt_arr[0])
    if not math.isclose(dt, problem.Ts, rel_tol=1e-9):
        raise InvalidDataError(f"{where}: {dt_keys[0]}", f"is {dt:g} but problem {problem.name!r} samples at "
                                                         f"Ts = {problem.Ts:g}")
    if k == 0:
        AK, BK, CK = np.zeros((0, 0)), np.zeros((0, p)), np.zeros((m, 0))
    try:
        return Controller(AK=AK, BK=BK, CK=CK, DK=DK, dt=dt)
    except InvalidDataError as exc:
        raise InvalidDataError(f"{where}: {exc.field}", exc.reason) from None


def _json_objects(path: Path, text: str) -> list[tuple[Any, str]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidDataError(str(path), f"not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    if isinstance(data, list):
        if not data:
            raise InvalidDataError(str(path), "holds an empty list: no controller to score")
        return [(d, f"{path}[{i}]") for i, d in enumerate(data)]
    return [(data, str(path))]


def _jsonl_objects(path: Path, text: str) -> list[tuple[Any, str]]:
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append((json.loads(line), f"{path}:{lineno}"))
        except json.JSONDecodeError as exc:
            raise InvalidDataError(f"{path}:{lineno}", f"not valid JSON ({exc.msg} at column {exc.colno})") from None
    if not out:
        raise InvalidDataError(str(path), "holds no line: no controller to score")
    return out


def read_controllers(path: str | Path, problem: "Problem") -> list[tuple[Controller, str]]:  # noqa: F821
    """Every controller in the file ``path``, checked against ``problem``.

    Parameters
    ----------
    path : str or Path
        A ``.json``, ``.jsonl``, ``.npz`` or ``.mat`` file (module docstring).
    problem : problems.Problem

    Returns
    -------
    list of (Controller, str)
        Each controller with where it came from (``file``, ``file:line`` or ``file[index]``).

    Raises
    ------
    InvalidDataError
        Naming the file (and line) and the field, for anything unreadable or malformed.
    """
    path = Path(path)
    name = str(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS and suffix != ".ndjson":
        raise InvalidDataError(name, f"unknown format {suffix or '(no suffix)'!r}; use {', '.join(FORMATS)}")
    if not path.is_file():
        raise InvalidDataError(name, "no such file")
    if suffix in (".json", ".jsonl", ".ndjson"):
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InvalidDataError(name, f"cannot read ({type(exc).__name__}: {exc})") from None
        objects = _json_objects(path, text) if suffix == ".json" else _jsonl_objects(path, text)
    elif suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as archive:
                objects = [({k: archive[k] for k in archive.files}, name)]
        except (OSError, ValueError) as exc:
            raise InvalidDataError(name, f"not a readable .npz archive ({exc})") from None
    else:
        try:
            variables = scipy.io.loadmat(str(path))
        except (OSError, ValueError, NotImplementedError) as exc:
            raise InvalidDataError(name, f"not a readable MATLAB .mat file ({exc})") from None
        objects = [({k: v for k, v in variables.items() if not k.startswith("__")}, name)]
    return [(controller_from_mapping(data, problem, where), where) for data, where in objects]


def as_controller(obj: Any, problem: "Problem", where: str = "controller") -> Controller:  # noqa: F821
    """A `Controller`, python-control ``StateSpace`` or mapping as a `Controller` checked against ``problem``."""
    if isinstance(obj, Controller):
        data: Any = {"AK": obj.AK, "BK": obj.BK, "CK": obj.CK, "DK": obj.DK, "dt": obj.dt}
    elif isinstance(obj, Mapping):
        data = obj
    elif all(hasattr(obj, a) for a in ("A", "B", "C", "D", "dt")):  # a python-control StateSpace
        if not obj.dt:
            raise InvalidDataError(f"{where}: dt", "the state-space is continuous-time; the controller must be "
                                                   f"discrete with the problem's Ts = {problem.Ts:g}")
        data = {"A": obj.A, "B": obj.B, "C": obj.C, "D": obj.D, "dt": 1.0 if obj.dt is True else obj.dt}
    else:
        raise InvalidDataError(where, f"expected a bench.Controller, a python-control StateSpace or a mapping of "
                                      f"AK, BK, CK, DK and dt; got {type(obj).__name__}")
    return controller_from_mapping(data, problem, where)


# --------------------------------------------------------------------------- policies
def load_policy(spec: str) -> Any:
    """Import the policy named by ``"module:callable"`` or ``"path/to/file.py:callable"``.

    The attribute may be dotted (``"pkg.mod:agent.policy"``). Raises `InvalidDataError` naming
    ``--policy`` when the module cannot be imported or has no such attribute.
    """
    module_name, sep, attr = str(spec).rpartition(":")
    if not sep or not module_name or not attr:
        raise InvalidDataError("--policy", f"expected MODULE:CALLABLE or path/to/file.py:CALLABLE, got {spec!r}")
    try:
        if module_name.endswith(".py"):
            file = Path(module_name)
            if not file.is_file():
                raise InvalidDataError("--policy", f"no such file {module_name!r}")
            unique = "_lqgbench_policy_" + hashlib.sha1(str(file.resolve()).encode()).hexdigest()[:12]
            loader_spec = importlib.util.spec_from_file_location(unique, file)
            module = importlib.util.module_from_spec(loader_spec)
            sys.modules[unique] = module
            loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except LqgBenchError:
        raise
    except Exception as exc:  # noqa: BLE001 - the user's module; say what went wrong on one line
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise InvalidDataError("--policy", f"cannot import {module_name!r} ({type(exc).__name__}: {first})") from None
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise InvalidDataError("--policy", f"{module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def simulation_settings(simulation: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """`SIMULATION_DEFAULTS` updated with ``simulation`` (unknown keys and bad values are errors)."""
    out = dict(SIMULATION_DEFAULTS)
    for key, value in (simulation or {}).items():
        if key not in out:
            raise InvalidDataError("simulation", f"unknown setting {key!r}; known: {', '.join(out)}")
        if value is None:
            continue
        kind = type(SIMULATION_DEFAULTS[key])
        try:
            v = kind(value)
        except (TypeError, ValueError):
            raise InvalidDataError(f"simulation.{key}", f"expected a number, got {value!r}") from None
        if isinstance(value, bool) or not (v >= 0 if key in ("burn_in", "max_delay") else v > 0) or not math.isfinite(v):
            raise InvalidDataError(f"simulation.{key}", f"must be {'>= 0' if key in ('burn_in', 'max_delay') else '> 0'}, "
                                                        f"got {value!r}")
        out[key] = v
    if out["episodes"] < 2:
        raise InvalidDataError("simulation.episodes", f"must be at least 2 (for a confidence interval), got {out['episodes']}")
    if out["steps"] % 4:
        raise InvalidDataError("simulation.steps", f"must be a multiple of 4, got {out['steps']}")
    if not 0 < out["tol"] < 1:
        raise InvalidDataError("simulation.tol", f"must be in (0, 1), got {out['tol']}")
    if out["max_gain"] <= 1:
        raise InvalidDataError("simulation.max_gain", f"must be > 1, got {out['max_gain']}")
    return out


# --------------------------------------------------------------------------- rows
def check_label(name: Any) -> str:
    """``name`` as a row label: non-empty text on one line, not the name of a registered method."""
    if not isinstance(name, str) or not name.strip() or "\n" in name or name != name.strip():
        raise InvalidDataError("--name", f"must be a non-empty label on one line without surrounding spaces, "
                                         f"got {name!r}")
    if name in method_registry.names():
        raise InvalidDataError("--name", f"{name!r} is a registered method; choose a label of your own")
    return name


def _problem(problem: Any) -> "Problem":  # noqa: F821
    return problem_registry.get(problem) if isinstance(problem, str) else problem


def _params(params: Mapping[str, Any] | None, split_by: Sequence[str]) -> tuple[dict[str, Any], tuple[str, ...]]:
    out = {}
    for key, value in (params or {}).items():
        if not isinstance(key, str) or not key:
            raise InvalidDataError("--param", f"names must be non-empty text, got {key!r}")
        out[key] = to_jsonable(value)
    split = tuple(split_by or ())
    for key in split:
        if key not in out:
            raise InvalidDataError("--split-by", f"{key!r} is not a parameter of these rows; "
                                                 f"given: {', '.join(sorted(out)) or '(none)'}")
    return dict(sorted(out.items())), split


def _identity(problem: "Problem", name: str, params: dict[str, Any], seed: int,  # noqa: F821
              split: tuple[str, ...]) -> dict[str, Any]:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidDataError("--seed", f"must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    series = Series(split_by=split, style="points" if split else "pareto").describe(name, params)
    row = {"cell_id": cell_id(problem.name, name, params, seed), "problem": problem.name, "method": name,
           "method_id": method_id(name, params), "params": params, "seed": seed, "access": "external",
           "origin": "external", "series": to_jsonable(series)}
    row.update(reference_columns(problem))
    return row


def _levels(support_level: Any, problem: "Problem") -> tuple[float, ...] | None:  # noqa: F821
    """``support_level`` checked against the problem's inputs (None stays None)."""
    if support_level is None:
        return None
    return tuple(PerturbationLevel.of(support_level, problem.n_inputs, field="--support-level").levels.tolist())


def controller_row(problem: "Problem", controller: Controller, *, name: str, params: dict[str, Any],  # noqa: F821
                   seed: int, source: str, split: tuple[str, ...] = (), support_level: Any = None) -> dict[str, Any]:
    """The row of a checked controller, scored exactly by `bench.score` (not written); with
    ``support_level`` also over that input-perturbation set (`bench.kernel.support`)."""
    row = _identity(problem, name, params, seed, split)
    row.update(external_score_columns(problem, controller, support_level), controller=controller.to_dict(),
               solver_status=f"external: scored from {source}", info={"source": source})
    row.update(collect())
    return row


def external_score_columns(problem: "Problem", controller: Controller,  # noqa: F821
                           support_level: Any = None) -> dict[str, Any]:
    """`bench.harness.runner.score_columns` for a user's controller: an unstable loop's margins are
    ``nan`` (not measured), never the scorer's ``m_d = 1``."""
    out = score_columns(problem, controller, support_level)
    if out.get("stable") is False:
        out.update(_NO_MARGINS)
    return out


def policy_row(problem: "Problem", policy: Any, *, name: str, params: dict[str, Any], seed: int,  # noqa: F821
               source: str, spaces: str = "raw", limit: float = LIMIT, simulation: Mapping[str, Any] | None = None,
               split: tuple[str, ...] = ()) -> dict[str, Any]:
    """The row of a policy, scored by simulation (`bench.toolkit.estimated_margins`; not written)."""
    if np.any(problem.D):
        raise InvalidDataError("--policy", f"problem {problem.name!r} has D != 0; policies are simulated on strictly "
                                           "proper plants (D = 0) only")
    if spaces not in SPACE_MODES:
        raise InvalidDataError("--spaces", f"must be one of {', '.join(SPACE_MODES)}; got {spaces!r}")
    sim = simulation_settings(simulation)
    row = _identity(problem, name, params, seed, split)
    batch = as_batch_policy(policy, problem.n_inputs)
    if spaces != "raw":
        batch = SpacePolicy(batch, Spaces.of(problem, spaces, spaces, limit))
    t0 = time.perf_counter()
    try:
        est = estimate_margins(problem, batch, seed=row["seed"], on_divergence="return", **sim)
    except LqgBenchError:
        raise
    except Exception as exc:  # noqa: BLE001 - the user's policy raised; one line naming it
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise InvalidDataError("--policy", f"{source} raised {type(exc).__name__} in simulation: {first}") from None
    lqg = row["lqg_cost"]
    row.update(_NO_DISK)
    row.update(estimated=True, stable=est.stable, spectral_radius=math.nan, cost=est.cost,
               cost_ratio=est.cost / lqg if math.isfinite(lqg) else math.nan,
               cost_mc=est.cost, cost_mc_halfwidth=est.cost_halfwidth,
               cost_ci_low=est.cost - est.cost_halfwidth, cost_ci_high=est.cost + est.cost_halfwidth,
               gain_margin_low=est.gain_margin_low, gain_margin_high=est.gain_margin_high,
               delay_margin_steps=est.delay_margin_steps if est.stable else None,
               delay_margin_s=est.delay_margin_s, bounds=est.bounds(), controller=None,
               score_time=time.perf_counter() - t0,
               solver_status=f"external: policy {source} scored by simulation ({sim['episodes']} episodes x "
                             f"{sim['steps']} steps)",
               info={"source": source, "spaces": spaces, "limit": float(limit), "simulation": sim})
    if est.stable:
        row.update(status="ok", error=None)
    else:
        row.update(status="failed", cost_ci_low=math.nan, cost_ci_high=math.nan,
                   error="closed loop diverges in simulation without any perturbation (unstable; no margins)")
    row.update(collect())
    return row


def _write(rows: list[dict[str, Any]], db: str | Path, command: str | None) -> list[dict[str, Any]]:
    if command is not None:
        for row in rows:
            row["command"] = command
    with Store(db) as store:
        store.check()  # never add rows to a damaged file
        store.write_many(rows)
        stored = {r["cell_id"]: r for r in store.rows(cell_ids=[r["cell_id"] for r in rows])}
    return [stored[r["cell_id"]] for r in rows]


def submit(problem: Any, controller: Any = None, *, policy: Any = None, name: str, db: str | Path = DEFAULT_PATH,
           params: Mapping[str, Any] | None = None, seed: int = 0, spaces: str = "raw", limit: float = LIMIT,
           simulation: Mapping[str, Any] | None = None, split_by: Sequence[str] = (),
           command: str | None = None, support_level: Any = None) -> dict[str, Any]:
    """Score one controller or policy on ``problem`` and store it as a row (module docstring).

    Parameters
    ----------
    problem : str or problems.Problem
        A registered problem name, or a `Problem`.
    controller : Controller, python-control StateSpace, mapping, str or Path, optional
        A linear controller (scored exactly), or a file holding exactly one.
    policy : callable, object or str, optional
        A policy (scored by simulation): an ``obs -> action`` callable, a batch policy
        (``initial_state``/``act``), or ``"module:callable"`` to import one. Give ``controller`` or
        ``policy``, not both.
    name : str
        The row's label (its ``method``); not the name of a registered method.
    db : str or Path
        The results store (created if missing; nothing is written on error).
    params : mapping, optional
        Recorded as the row's parameters (part of its id and ``method_id``).
    seed : int
        The row's seed (part of its id; the policy's simulation seed).
    spaces : {"raw", "bounded", "normalised"}
        Units of a policy's observations and actions (module docstring).
    limit : float
        Bound of the bounded and normalised spaces, in LQG standard deviations.
    simulation : mapping, optional
        Settings of a policy's simulation (`SIMULATION_DEFAULTS`).
    split_by : sequence of str
        Parameters each of whose values makes a series of its own.
    command : str, optional
        Recorded in the row's ``command`` column.
    support_level : float or tuple of float, optional
        Also score a controller over the input-perturbation set of this level (`bench.kernel.support`;
        not for policies, which are scored by simulation).

    Returns
    -------
    dict
        The row as stored (`bench.harness.store.Store.rows` format).

    Examples
    --------
    >>> import os, tempfile, problems
    >>> from bench.kernel.lqg_solution import lqg_solution
    >>> p = problems.get("doyle")
    >>> row = submit(p, lqg_solution(p).controller, name="my-lqg", db=os.path.join(tempfile.mkdtemp(), "r.sqlite"))
    >>> row["access"], row["status"], round(row["cost_ratio"], 9)
    ('external', 'ok', 1.0)
    """
    prob = _problem(problem)
    label = check_label(name)
    clean, split = _params(params, split_by)
    if (controller is None) == (policy is None):
        raise InvalidDataError("submit", "give a controller or a policy (exactly one)")
    if policy is not None and support_level is not None:
        raise InvalidDataError("--support-level", "applies to controllers (scored exactly), not to a policy")
    if policy is not None:
        source = policy if isinstance(policy, str) else getattr(policy, "__qualname__", type(policy).__qualname__)
        obj = load_policy(policy) if isinstance(policy, str) else policy
        row = policy_row(prob, obj, name=label, params=clean, seed=seed, source=str(source), spaces=spaces,
                         limit=limit, simulation=simulation, split=split)
    else:
        if isinstance(controller, (str, Path)):
            found = read_controllers(controller, prob)
            if len(found) != 1:
                raise InvalidDataError(str(controller), f"holds {len(found)} controllers; use score_files for several")
            ctrl, source = found[0]
        else:
            ctrl, source = as_controller(controller, prob), "python (bench.harness.submit.submit)"
        row = controller_row(prob, ctrl, name=label, params=clean, seed=seed, source=source, split=split,
                             support_level=_levels(support_level, prob))
    return _write([row], db, command)[0]


def score_files(problem: Any, paths: Iterable[str | Path], *, name: str, db: str | Path = DEFAULT_PATH,
                params: Mapping[str, Any] | None = None, seed: int = 0, split_by: Sequence[str] = (),
                command: str | None = None, support_level: Any = None) -> list[dict[str, Any]]:
    """Score every controller in ``paths`` and store them all, or nothing (module docstring).

    The ``k``-th controller (across the files, in order) is stored with seed ``seed + k``. Returns
    the stored rows, in that order. ``support_level`` as in `submit`.

    Raises
    ------
    InvalidDataError
        For the first file, line or field that is wrong (nothing is written).
    """
    prob = _problem(problem)
    label = check_label(name)
    clean, split = _params(params, split_by)
    _identity(prob, label, clean, seed, split)  # checks the seed before any file is read
    paths = list(paths)
    if not paths:
        raise InvalidDataError("FILE", "no controller file given")
    found = [item for path in paths for item in read_controllers(path, prob)]
    levels = _levels(support_level, prob)
    rows = [controller_row(prob, ctrl, name=label, params=clean, seed=seed + k, source=where, split=split,
                           support_level=levels) for k, (ctrl, where) in enumerate(found)]
    return _write(rows, db, command)
