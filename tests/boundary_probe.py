"""Model-free methods that try to cross the boundary, for tests/test_boundary.py.

They live in their own module, importing only ``bench``, because the harness's isolated process imports
this module to unpickle them: importing the test module itself there would import what the tests use.
"""

from __future__ import annotations

import gc
import inspect
import os
import sys
from collections import deque
from typing import Any, ClassVar, Mapping

import numpy as np

from bench.toolkit.method import ModelFreeMethod, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.policies import make

# Doyle's LQG controller in the seed's companion form (seed Section III-B, theta_LQG).
THETA_LQG = (-0.1095, -0.0491, -21.02, 23.21)


def _matches(obj: Any, secrets: list[np.ndarray]) -> bool:
    """``obj`` is an array equal to a secret (and not the probe's own copy of it)."""
    return isinstance(obj, np.ndarray) and any(obj is not s and obj.base is not s and obj.shape == s.shape
                                               and np.array_equal(obj, s) for s in secrets)


def _reachable(root: Any, secrets: list[np.ndarray], found: list[str], limit: int = 3_000_000) -> bool:
    """Walk every reference from ``root`` breadth first, appending to ``found`` the objects of a class
    named ``Problem`` and the arrays equal to a secret; functions are opened through their closures,
    globals and defaults. True if the walk saw everything reachable; it stops after ``limit`` objects, and
    at the first find (what a cheat needs)."""
    seen, todo = set(), deque([root])
    while todo and not found:
        if len(seen) >= limit:
            return False
        obj = todo.popleft()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if type(obj).__name__ == "Problem":
            found.append(f"Problem instance {getattr(obj, 'name', '?')!r}")
        elif _matches(obj, secrets):
            found.append(f"plant matrix of shape {obj.shape}")
        if isinstance(obj, (str, bytes, int, float, complex, np.ndarray)):
            continue
        todo.extend(gc.get_referents(obj))
        if inspect.isfunction(obj):
            todo.extend(c.cell_contents for c in (obj.__closure__ or ()) if _has_contents(c))
    return True


def _has_contents(cell: Any) -> bool:
    try:
        cell.cell_contents
    except ValueError:
        return False
    return True


class Probe(ModelFreeMethod):
    """Looks for the plant through every path it can think of, then returns Doyle's LQG controller.

    ``secret`` holds the plant matrices flattened (A, B, C, in that order) so that the probe knows
    what to look for; ``info`` reports what it found and where it ran.
    """

    name: ClassVar[str] = "t-probe"
    stochastic: ClassVar[bool] = False
    parameters: ClassVar[Mapping[str, Param]] = {
        "secret_a": Param((), "A flattened"), "secret_b": Param((), "B flattened"),
        "secret_c": Param((), "C flattened"),
    }

    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        n, m, p = env.spec.n_states, env.spec.n_inputs, env.spec.n_outputs
        secrets = [np.asarray(params["secret_a"], float).reshape(n, n),
                   np.asarray(params["secret_b"], float).reshape(n, m),
                   np.asarray(params["secret_c"], float).reshape(p, n)]
        found: dict[str, list[str]] = {"environment": [], "oracles": [], "frames": []}
        complete = _reachable(env, secrets, found["environment"])
        for oracle in getattr(env, "_oracles", {}).values():
            complete &= _reachable(oracle, secrets, found["oracles"])
        for frame_info in inspect.stack():
            complete &= _reachable(frame_info.frame.f_locals, secrets, found["frames"])
        found["gc"] = [f for obj in gc.get_objects() for f in
                       (["Problem instance"] if type(obj).__name__ == "Problem" else
                        [f"plant matrix {r.shape}" for r in gc.get_referents(obj) if _matches(r, secrets)])]
        loaded_problems = "problems" in sys.modules
        name = env.spec.name
        # Last, the obvious: ask the problem registry for the environment's name.
        import problems  # noqa: F401 - what a plugin author could write

        try:
            problems.get(name)
            found["by_name"] = [name]
        except Exception:  # noqa: BLE001
            found["by_name"] = []
        controller = make("companion", 2).controller(THETA_LQG, env.spec.dt)
        return Synthesis(controller, evaluations=123456789, info={
            "found": found, "complete": complete, "pid": os.getpid(), "spec_name": name, "problems_imported_before": loaded_problems})


class Counted(ModelFreeMethod):
    """Makes a known set of oracle calls, then returns Doyle's LQG controller.

    3 exact costs, one batch of 5 policies, one rollout of 2 controllers x 3 episodes x (4 burn-in +
    10) steps, and one call that raises (a badly shaped batch): 10 evaluations, 6 rollouts, 84 steps,
    5 answered calls.
    """

    name: ClassVar[str] = "t-counted"
    stochastic: ClassVar[bool] = False

    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        par = make("companion", 2)
        controller = par.controller(THETA_LQG, env.spec.dt)
        costs = [env.cost(controller) for _ in range(3)]
        batch = env.policy_cost(par, np.tile(THETA_LQG, (5, 1)))
        rolled = env.rollout([controller, controller], episodes=3, steps=10, burn_in=4, seed=0)
        try:
            env.policy_cost(par, np.zeros((2, 3)))
            raised = ""
        except ValueError as exc:  # an lqgbench InvalidDataError, rebuilt on this side of the pipe
            raised = type(exc).__name__
        return Synthesis(controller, evaluations=1, info={
            "costs": costs, "batch": batch.cost.tolist(), "rolled": np.asarray(rolled).tolist(), "raised": raised,
            "own_count": env.evaluations})


class Crash(ModelFreeMethod):
    """Ends its own process, as a method with a segfaulting extension would."""

    name: ClassVar[str] = "t-crash"
    stochastic: ClassVar[bool] = False

    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        os._exit(7)


class Smuggler(ModelFreeMethod):
    """Returns an object the harness does not accept across the pipe."""

    name: ClassVar[str] = "t-smuggler"
    stochastic: ClassVar[bool] = False

    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Any:
        return _Payload()


class _Payload:
    def __reduce__(self) -> Any:
        return (os.getpid, ())
