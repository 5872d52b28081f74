"""The isolated process a model-free method runs in (``python -m bench.harness.agent``, started by
`bench.harness.isolation`).

It never receives a `Problem`: per cell it gets the method object, the environment's `EnvSpec` (an
opaque id and sizes), the names of the oracles offered, the parameters and the seed, and builds an
`bench.toolkit.environment.Environment` whose oracles forward every call to the harness over the
pipe. The protocol is on a duplicate of the original standard output; file descriptor 1 itself is
pointed at standard error, so that what a method prints cannot corrupt it. The process exits when
the harness closes the pipe or goes away.
"""

from __future__ import annotations

import os
import pickle
import sys
import threading
import time
import traceback
from typing import Any

from bench.harness.capture import capture_warnings
from bench.harness.channel import Channel, ErrorReport, Memo
from bench.harness.store import to_jsonable
from bench.toolkit.environment import Environment
from bench.toolkit.method import Synthesis
from bench.toolkit.policies import Parametrisation


class _RemoteOracle:
    """One oracle of the harness's environment, answered over the pipe (a policy form crosses once per
    cell: `bench.harness.channel.Ref`)."""

    __slots__ = ("_channel", "_name", "_memo")

    def __init__(self, channel: Any, name: str, memo: Memo) -> None:
        self._channel = channel
        self._name = name
        self._memo = memo

    def __call__(self, *args: Any) -> Any:
        new: list[tuple[int, Any]] = []
        args = tuple(self._memo.refer(a, a.key, new) if isinstance(a, Parametrisation) else a for a in args)
        self._channel.send("call", self._name, args, new)
        kind, value = self._channel.receive()
        if kind == "error":
            raise value.rebuild()
        return value


def _watch_parent(parent: int) -> None:
    """Exit when the harness's process has gone (its pid is no longer our parent)."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(3)


def _send(channel: Any, *message: Any) -> bool:
    """Send ``message``; False when the harness has closed the pipe (a cell past its timeout)."""
    try:
        channel.send(*message)
    except (BrokenPipeError, EOFError):
        return False
    return True


def _run(channel: Any, method: Any, spec: Any, offers: tuple[str, ...], params: Any, seed: int) -> bool:
    """Run one cell and send its outcome; False when the harness has gone, so that the process ends
    quietly (the harness has already written the cell's row)."""
    memo = Memo()
    env = Environment(spec, {name: _RemoteOracle(channel, name, memo) for name in offers})
    with capture_warnings() as log:  # sent with the result: the harness stores them with the row
        try:
            synthesis = method.synthesize(env, params, seed)
        except Exception as exc:  # noqa: BLE001 - the harness writes the failed row
            tb = "".join(traceback.format_tb(exc.__traceback__)[-4:]).rstrip()
            return _send(channel, "raised", ErrorReport.of(exc, tb), env.usage().to_dict(), log.to_list())
    if isinstance(synthesis, Synthesis):  # facts as JSON values, so that any plugin's info can cross
        synthesis = Synthesis(synthesis.controller, synthesis.iterations, synthesis.evaluations,
                              synthesis.converged, str(synthesis.solver_status or ""), to_jsonable(synthesis.info))
    return _send(channel, "done", synthesis, env.usage().to_dict(), log.to_list())


def main() -> None:
    """Serve cells until the harness closes the pipe."""
    protocol_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # prints (also from C libraries) go to standard error
    sys.stdout = sys.stderr
    protocol_in = os.fdopen(os.dup(0), "rb")
    channel = Channel(protocol_in, protocol_out, trusted=True)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    try:
        kind, paths = channel.receive()
    except EOFError:
        return
    sys.path[:] = list(dict.fromkeys([*paths, *sys.path]))  # the harness's: plugins and test modules import
    while True:
        try:
            message = channel.receive()
        except EOFError:
            return
        if message[0] != "run":
            continue
        _, method_blob, spec, offers, params, seed = message
        try:
            method = pickle.loads(method_blob)
        except Exception as exc:  # noqa: BLE001
            if not _send(channel, "raised", ErrorReport.of(exc, "while loading the method in its isolated process"),
                         {}):
                return
            continue
        if not _run(channel, method, spec, offers, params, seed):
            return


if __name__ == "__main__":
    main()
