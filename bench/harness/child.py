"""A child interpreter of this process, and the pipe to it: what a model-free method's agent
(`bench.harness.isolation`) and a Dask worker's cell process (`bench.harness.cell_process`) both are.

The child is a fresh interpreter started with `subprocess` (``python -c BOOT``: nothing of this
process's memory is inherited, and a daemonic process, as a Dask worker usually is, may start it);
messages cross its standard input and output as length-prefixed pickles (`bench.harness.channel`).
"""

from __future__ import annotations

import subprocess
import sys

from bench.harness.channel import Channel

#: Seconds a child is given to exit after its pipe closes, before it is killed.
EXIT_GRACE = 2.0


class ChildInterpreter:
    """A child interpreter running ``boot`` and the `Channel` to it.

    Parameters
    ----------
    boot : str
        The code the child runs (``python -c``).
    trusted : bool
        Whether what the child sends may be any pickle (`Channel`); False for code that is not ours.

    Attributes
    ----------
    paths : list of str
        This process's ``sys.path`` when the child started (the child imports from it).
    """

    def __init__(self, boot: str, *, trusted: bool) -> None:
        self.process = subprocess.Popen([sys.executable, "-c", boot], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, close_fds=True)
        self.channel = Channel(self.process.stdout, self.process.stdin, trusted=trusted)  # type: ignore[arg-type]
        self.paths = list(sys.path)

    def alive(self) -> bool:
        """Whether the interpreter is still running."""
        return self.process.poll() is None

    def close(self) -> None:
        """Close the pipe (the child exits), killing it if it does not exit within `EXIT_GRACE` seconds."""
        self._close_streams()
        try:
            self.process.wait(timeout=EXIT_GRACE)
        except subprocess.TimeoutExpired:
            self.kill()

    def kill(self) -> None:
        """Stop the child now (after a timeout or an interruption: it may be mid-computation)."""
        if self.alive():
            self.process.kill()
        self.process.wait()
        self._close_streams()

    def _close_streams(self) -> None:
        for stream in (self.process.stdin, self.process.stdout):
            try:
                stream.close()  # type: ignore[union-attr]
            except OSError:
                pass
