"""The pipe between the harness and an isolated model-free method: framing and what may cross it.

Messages are length-prefixed pickles on a byte stream. What the harness reads from the method's
process is unpickled by `Channel` with an allowlist (`ALLOWED`): built-in containers and numbers, numpy
arrays and scalars, and the few lqgbench types an oracle call or a result needs (`Controller`, the
policy forms of `bench.toolkit.policies`, `Synthesis`). Anything else is refused, so a method cannot
make the harness's process run code by sending it a crafted object. Errors cross as text
(`ErrorReport`) and are rebuilt on the other side as the same exception type where it is allowed.
"""

from __future__ import annotations

import builtins
import importlib
import io
import os
import pickle
from dataclasses import dataclass
from typing import Any, BinaryIO

#: ``module -> names`` that may be unpickled from the method's side of the pipe.
ALLOWED: dict[str, frozenset[str]] = {
    "builtins": frozenset({"dict", "list", "tuple", "set", "frozenset", "complex", "slice", "range", "bytearray"}),
    "numpy": frozenset({"ndarray", "dtype"}),
    "numpy.core.multiarray": frozenset({"_reconstruct", "scalar"}),
    "numpy._core.multiarray": frozenset({"_reconstruct", "scalar"}),
    "numpy.core.numeric": frozenset({"_frombuffer"}),
    "numpy._core.numeric": frozenset({"_frombuffer"}),
    "numpy.dtypes": frozenset({"Float64DType", "Int64DType", "BoolDType", "Complex128DType", "Float32DType",
                               "Int32DType"}),
    "bench.kernel.controller": frozenset({"Controller"}),
    "bench.toolkit.policies": frozenset({"Parametrisation", "_Term"}),
    "bench.toolkit.method": frozenset({"Synthesis"}),
    "bench.harness.channel": frozenset({"ErrorReport", "Ref"}),
}
# Bytes asked of the pipe per read (a message and its length usually arrive in one).
_READ_CHUNK = 1 << 16
#: Exception types rebuilt by name on the receiving side (others arrive as `RuntimeError`).
_ERROR_MODULES = ("builtins", "bench.kernel.errors")


class RefusedObjectError(pickle.UnpicklingError):
    """A message named a type that may not cross the pipe."""


class _AllowlistUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if name in ALLOWED.get(module, ()):
            return super().find_class(module, name)
        raise RefusedObjectError(f"{module}.{name} may not cross the model-free boundary (allowed: numbers, "
                                 f"strings, containers, numpy arrays, Controller, policy forms, Synthesis)")


@dataclass(frozen=True)
class Ref:
    """An object sent earlier over the same channel (a policy form, which most oracle calls repeat),
    by its number: it crosses once per cell instead of with every call."""

    index: int


class Memo:
    """The sending side of `Ref`: objects by value key, each numbered when first sent."""

    def __init__(self) -> None:
        self._index: dict[Any, int] = {}

    def refer(self, obj: Any, key: Any, new: list[tuple[int, Any]]) -> Ref:
        """A `Ref` to ``obj`` (known by ``key``); appended to ``new`` the first time."""
        if key not in self._index:
            self._index[key] = len(self._index)
            new.append((self._index[key], obj))
        return Ref(self._index[key])


@dataclass(frozen=True)
class ErrorReport:
    """An exception as text: its type's module and name, its message, its traceback, its attributes."""

    module: str
    name: str
    message: str
    traceback: str = ""
    fields: tuple[tuple[str, str], ...] = ()

    @classmethod
    def of(cls, exc: BaseException, traceback: str = "") -> "ErrorReport":
        """The report of ``exc`` (string attributes such as ``field`` and ``reason`` kept)."""
        fields = tuple((k, v) for k, v in vars(exc).items() if isinstance(v, str))
        return cls(type(exc).__module__, type(exc).__qualname__, str(exc), traceback, fields)

    def rebuild(self) -> BaseException:
        """The exception again: the same type for a built-in or lqgbench error, else a `RuntimeError`."""
        if self.module in _ERROR_MODULES:
            module = builtins if self.module == "builtins" else importlib.import_module(self.module)
            kind = getattr(module, self.name, None)
            if isinstance(kind, type) and issubclass(kind, Exception):
                exc = kind.__new__(kind)
                Exception.__init__(exc, self.message)
                for key, value in self.fields:
                    setattr(exc, key, value)
                return exc
        return RuntimeError(f"{self.module}.{self.name}: {self.message}")

    def describe(self) -> str:
        """``Type: message`` and the traceback (a row's ``error`` text)."""
        head = f"{self.name}: {self.message}"
        return f"{head}\n{self.traceback}" if self.traceback else head


class Channel:
    """One end of the pipe: `send` a message, `receive` the next.

    Each message is an 8-byte little-endian length and a pickle of that many bytes, written and read
    with one system call where the pipe allows (a round trip of a policy batch costs about 0.1 ms
    more than the oracle itself: ``benchmarks/isolation_overhead.py``).

    Parameters
    ----------
    reader, writer : binary file objects
        The two directions (only their file descriptors are used).
    trusted : bool
        Whether what is read comes from the harness (unpickled as is) or from a method's process
        (unpickled through the allowlist).
    """

    def __init__(self, reader: BinaryIO, writer: BinaryIO, *, trusted: bool) -> None:
        self._streams = (reader, writer)  # kept open for as long as the channel lives
        self._in = reader.fileno()
        self._out = writer.fileno()
        self._trusted = trusted
        self._pending = bytearray()  # read from the pipe beyond the last message

    def send(self, *message: Any) -> None:
        """Write one message (a tuple)."""
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(len(data).to_bytes(8, "little") + data)
        while view:
            view = view[os.write(self._out, view):]

    def receive(self) -> tuple[Any, ...]:
        """The next message; `EOFError` when the other side has gone."""
        size = int.from_bytes(self._read(8), "little")
        data = self._read(size)
        if self._trusted:
            return pickle.loads(data)
        return _AllowlistUnpickler(io.BytesIO(data)).load()

    def _read(self, size: int) -> bytes:
        while len(self._pending) < size:
            chunk = os.read(self._in, max(size - len(self._pending), _READ_CHUNK))
            if not chunk:
                raise EOFError("the other end of the channel has gone")
            self._pending += chunk
        data = bytes(self._pending[:size])
        del self._pending[:size]
        return data


def check_crossable(obj: Any) -> None:
    """Raise `RefusedObjectError` if ``obj`` could not cross the pipe from a method's process."""
    _AllowlistUnpickler(io.BytesIO(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))).load()


__all__ = ["ALLOWED", "Channel", "ErrorReport", "Memo", "Ref", "RefusedObjectError", "check_crossable"]
