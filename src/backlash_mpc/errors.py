"""The project's exception hierarchy.

Every error raised on purpose by backlash-mpc derives from :class:`BacklashMPCError`.
Errors about user-supplied data also derive from the matching builtin
(:class:`ValueError` or :class:`TypeError`), so code that already catches those keeps
working. No solver backend's own exception leaks out: adapters wrap them in
:class:`SolverError`.
"""

from __future__ import annotations


class BacklashMPCError(Exception):
    """Base class of every error raised by backlash-mpc."""


class ValidationError(BacklashMPCError, ValueError):
    """A value handed to the library has the wrong shape, range or content.

    The message names the field (``valves.backlash[1]``, ``gain``), what was expected
    and what was given.
    """

    def __init__(self, field: str, expected: str, got: object) -> None:
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{field}: expected {expected}, got {_describe(got)}")


class ValidationTypeError(BacklashMPCError, TypeError):
    """A value handed to the library has the wrong type."""

    def __init__(self, field: str, expected: str, got: object) -> None:
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{field}: expected {expected}, got {_describe(got)}")


class ModelError(BacklashMPCError, ValueError):
    """A model cannot be used the way it was asked to (e.g. a controller needs a
    strictly proper model)."""


class SolverError(BacklashMPCError, RuntimeError):
    """A solver backend is missing or failed in a way that is not a normal exit status."""


def _describe(value: object) -> str:
    """Short, readable description of a user-supplied value for error messages."""
    if isinstance(value, str) and value.startswith("<") and value.endswith(">"):
        return value[1:-1]  # already a description, e.g. "<shape 2 x 3>"
    text = repr(value)
    if len(text) > 80:
        text = text[:77] + "..."
    return text
