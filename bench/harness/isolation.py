"""Model-free cells run where the plant is not: a separate process that never receives the `Problem`.

`run_isolated` keeps the problem in the harness's process, builds its
`bench.toolkit.environment.Environment` there, and runs the method in an agent process
(`bench.harness.agent`, a fresh interpreter started with `subprocess`: nothing of this process's
memory is inherited, unlike a fork). The agent holds only a proxy environment whose oracles forward
each call over a pipe; this side answers it from its own environment, whose `Meter` counts
evaluations, rollouts and environment steps: the counts stored with the row, which the method cannot
alter. Oracle batches cross as numpy arrays (`bench.harness.channel`).

An agent serves one cell at a time and is reused for the next cell of the same harness process
(starting an interpreter and importing numpy, scipy and casadi costs about a second); it is
discarded, and a new one started for the next cell, whenever a cell ends in anything but a result
or a method's exception (a timeout, an interruption, a broken pipe).
"""

from __future__ import annotations

import atexit
import pickle
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from bench.harness.channel import ErrorReport, Ref, RefusedObjectError
from bench.harness.child import ChildInterpreter
from bench.kernel.errors import MethodError
from bench.toolkit.environment import Environment, Usage
from bench.toolkit.method import Method, Synthesis

_ROOT = str(Path(__file__).resolve().parents[2])
_BOOT = f"import sys; sys.path.insert(0, {_ROOT!r}); from bench.harness.agent import main; main()"


class IsolatedMethodError(MethodError):
    """The method raised in its isolated process; ``report`` holds its type, message and traceback."""

    def __init__(self, report: ErrorReport, warnings: list[dict[str, Any]] | None = None) -> None:
        super().__init__(report.describe())
        self.report = report
        self.warnings = list(warnings or [])


@dataclass(frozen=True)
class IsolatedResult:
    """What an isolated cell gives back.

    Attributes
    ----------
    synthesis : Synthesis
        The method's result (its ``info`` as JSON values).
    usage : Usage
        What the harness's environment answered (counted on this side of the pipe).
    reported : dict
        What the method's proxy environment counted (its own view, for comparison).
    warnings : list of dict
        The warnings raised in the agent process while the method ran (`bench.harness.capture`).
    """

    synthesis: Synthesis
    usage: Usage
    reported: dict[str, int]
    warnings: tuple[dict[str, Any], ...] = ()


class AgentProcess(ChildInterpreter):
    """One agent interpreter and the channel to it (what it sends back is checked: `Channel` untrusted)."""

    def __init__(self) -> None:
        super().__init__(_BOOT, trusted=False)
        self.channel.send("hello", self.paths)


_IDLE: list[AgentProcess] = []
_LOCK = threading.Lock()


def _acquire() -> AgentProcess:
    with _LOCK:
        while _IDLE:
            agent = _IDLE.pop()
            if agent.alive() and agent.paths == sys.path:
                return agent
            agent.kill()  # dead, or started before this process's import path changed
    return AgentProcess()


def _release(agent: AgentProcess) -> None:
    with _LOCK:
        _IDLE.append(agent)


def shutdown() -> None:
    """Close every idle agent of this process (registered to run at exit; an agent whose harness dies
    without it exits on its own within a second)."""
    with _LOCK:
        agents, _IDLE[:] = list(_IDLE), []
    for agent in agents:
        agent.close()


atexit.register(shutdown)


def _warnings(message: tuple[Any, ...]) -> list[dict[str, Any]]:
    """The warnings list of a "done" or "raised" message (plain dicts only; anything else is dropped)."""
    entries = message[3] if len(message) > 3 and isinstance(message[3], list) else []
    return [e for e in entries if isinstance(e, dict)]


def run_isolated(method: Method, env: Environment, params: Mapping[str, Any], seed: int) -> IsolatedResult:
    """Run ``method.synthesize`` in an agent process against ``env``, served from here.

    Parameters
    ----------
    method : Method
        A model-free method; it crosses to the agent by pickle, so its class must be importable there
        (defined at module level; the agent gets this process's ``sys.path``).
    env : Environment
        The harness's environment of the problem (`bench.toolkit.environment.make_environment`).
    params, seed
        As for ``synthesize``.

    Returns
    -------
    IsolatedResult

    Raises
    ------
    IsolatedMethodError
        The method raised (its report carries the agent's traceback).
    MethodError
        The method cannot be sent, returned something that may not cross, or its process died.
    """
    try:
        blob = pickle.dumps(method, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001
        raise MethodError(f"model-free method {method.name!r} cannot be sent to its isolated process "
                          f"({type(exc).__name__}: {exc}); define its class at module level") from None
    agent = _acquire()
    reusable = False
    forms: dict[int, Any] = {}  # policy forms the agent has sent, by number (`Ref`)
    try:
        message = ("run", blob, env.spec, env.offers(), dict(params), int(seed))
        try:
            agent.channel.send(*message)
        except OSError:  # an idle agent that died since it was kept: start another
            agent.kill()
            agent = AgentProcess()
            agent.channel.send(*message)
        while True:
            try:
                message = agent.channel.receive()
            except RefusedObjectError as exc:
                raise MethodError(f"the isolated method sent an object the harness refuses: {exc}") from None
            except (EOFError, OSError):
                code = agent.process.wait()
                raise MethodError(f"the method's isolated process ended (exit status {code}) before returning "
                                  f"a result") from None
            kind = message[0]
            if kind == "call":
                _, oracle, args, new = message
                try:
                    forms.update(new)
                    args = tuple(forms[a.index] if isinstance(a, Ref) else a for a in args)
                    value = env.call(str(oracle), *args)
                except Exception as exc:  # noqa: BLE001 - raised again in the method's process
                    agent.channel.send("error", ErrorReport.of(exc))
                else:
                    agent.channel.send("value", value)
            elif kind == "done":
                reusable = True
                return IsolatedResult(message[1], env.usage(), dict(message[2]), tuple(_warnings(message)))
            elif kind == "raised":
                reusable = True
                raise IsolatedMethodError(message[1], _warnings(message))
            else:
                raise MethodError(f"the isolated method sent an unknown message {kind!r}")
    finally:
        if reusable:
            _release(agent)
        else:
            agent.kill()


__all__ = ["AgentProcess", "IsolatedMethodError", "IsolatedResult", "run_isolated", "shutdown"]
