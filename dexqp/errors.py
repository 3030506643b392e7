"""One exception tree for dexqp.

    DexqpError
    ├── InputError          bad input: a file, a key, what was expected (CLI exit 2)
    │   └── SolverNotFound  a QP backend that is unknown or not installed
    └── NumericalError      a computation that could not be carried out
        ├── SolverFailure   a QP backend that returned no usable solution
        ├── SingularJacobian
        └── UnreachableSite

Every message is one line, so that the CLI can print it as it is.
"""

from __future__ import annotations

#: characters of an offending value shown in a message
VALUE_SHOWN_MAX = 200


def plain(value):
    """``value`` with numpy scalars and arrays as Python numbers and lists, so that its
    ``repr`` reads ``0.05``, never ``np.float64(0.05)``; long containers are cut (the
    message shows at most :data:`VALUE_SHOWN_MAX` characters of them anyway)."""
    if hasattr(value, "tolist") and hasattr(value, "dtype"):  # numpy scalar or array
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        items = [plain(v) for v in value[:VALUE_SHOWN_MAX]]
        return tuple(items) if isinstance(value, tuple) else items
    if isinstance(value, dict):
        return {k: plain(v) for k, v in list(value.items())[:VALUE_SHOWN_MAX]}
    if isinstance(value, str) and len(value) > VALUE_SHOWN_MAX:
        return value[:VALUE_SHOWN_MAX]
    if isinstance(value, int) and value.bit_length() > 256:  # never str() a 10^5-digit int
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    return value


def _cut(text: str) -> str:
    return text if len(text) <= VALUE_SHOWN_MAX else text[: VALUE_SHOWN_MAX - 3] + "..."


class DexqpError(Exception):
    """Base class of every error that dexqp raises on purpose."""


class InputError(DexqpError, ValueError):
    """Bad input, reported as ``FILE: KEY: expected WHAT, got GOT``.

    Args:
        key: dotted key of the offending entry (``sites[1].start``), or ``""``.
        expected: what a valid value would be.
        got: the offending value (its ``repr`` is shown, shortened).
        file: the file it came from, or ``None`` for input given in Python.
    """

    def __init__(self, key: str, expected: str, got: object = None, file: str | None = None):
        self.key = key
        self.expected = expected
        self.got = got
        self.file = file
        super().__init__(self._message())

    def _message(self) -> str:
        where = [_cut(str(self.file))] if self.file else []
        if self.key:
            where.append(_cut(str(self.key)))
        text = f"expected {self.expected}"
        if self.got is not None:
            shown = repr(plain(self.got))
            if len(shown) > VALUE_SHOWN_MAX:
                shown = shown[: VALUE_SHOWN_MAX - 3] + "..."
            text += f", got {shown}"
        return ": ".join(where + [text]).replace("\n", " ")

    def with_file(self, file: str) -> InputError:
        """The same error, attributed to ``file`` (if it has no file yet)."""
        if self.file is None:
            self.file = file
            self.args = (self._message(),)
        return self


class SolverNotFound(InputError):
    """A QP backend that is unknown or not installed; the message lists the available ones."""


class NumericalError(DexqpError, ArithmeticError):
    """A computation that could not be carried out (reported, never crashed on)."""


class SolverFailure(NumericalError):
    """A QP backend returned no solution, or one that violates its constraints."""


class SingularJacobian(NumericalError):
    """A Jacobian too close to singular for the quantity asked of it."""


class UnreachableSite(NumericalError):
    """A fingertip that cannot be placed on its site; names the site and the distance left."""
