"""The project's exception hierarchy.

Every error raised on purpose by backlash-mpc derives from :class:`BacklashMPCError`.
Errors about user-supplied data also derive from the matching builtin
(:class:`ValueError` or :class:`TypeError`), so code that already catches those keeps
working. No solver backend's own exception leaks out: adapters wrap them in
:class:`SolverError`.
"""

from __future__ import annotations


class BacklashMPCError(Exception):
    """Base class of every error raised by backlash-mpc.

    Catch it to handle any of the library's own errors in one place; the command line turns
    it into one line on standard error and exit code 2.

    Examples
    --------
    >>> from backlash_mpc import Valve
    >>> try:
    ...     Valve(backlash=-0.1, command_min=-1.0, command_max=1.0)
    ... except BacklashMPCError as error:
    ...     print(type(error).__name__)
    ValidationError
    """


class ValidationError(BacklashMPCError, ValueError):
    """A value handed to the library has the wrong shape, range or content.

    The message names the field (``valves.backlash[1]``, ``gain``), what was expected
    and what was given.

    Parameters
    ----------
    field : str
        The argument or file field, with its index where it has one (``move_max[2]``).
    expected : str
        What the field must be, in words (``"a value >= 0"``, ``"2 x 2"``).
    got : object
        What was given. A string in angle brackets is taken as a description of it
        (``"<shape 1 x 2>"``); anything else is shown by its ``repr``, shortened to 80
        characters.

    Examples
    --------
    >>> error = ValidationError("valves.backlash[1]", "a value >= 0", -0.1)
    >>> print(error)
    valves.backlash[1]: expected a value >= 0, got -0.1
    >>> isinstance(error, ValueError), error.field
    (True, 'valves.backlash[1]')
    """

    def __init__(self, field: str, expected: str, got: object) -> None:
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{field}: expected {expected}, got {_describe(got)}")


class ValidationTypeError(BacklashMPCError, TypeError):
    """A value handed to the library has the wrong type.

    Parameters
    ----------
    field : str
        The argument or file field.
    expected : str
        The type it must have, in words.
    got : object
        What was given (described as for :class:`ValidationError`).

    Examples
    --------
    >>> print(ValidationTypeError("steps", "an integer", "<str 'ten'>"))
    steps: expected an integer, got str 'ten'
    """

    def __init__(self, field: str, expected: str, got: object) -> None:
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{field}: expected {expected}, got {_describe(got)}")


class ModelError(BacklashMPCError, ValueError):
    """A model cannot be used the way it was asked to (e.g. a controller needs a
    strictly proper model).

    Examples
    --------
    >>> issubclass(ModelError, ValueError)
    True
    """


class SolverError(BacklashMPCError, RuntimeError):
    """A solver backend is missing or failed in a way that is not a normal exit status.

    A controller step never raises it for an infeasible or failed solve: the step holds the
    last command and reports the status. It is raised where no step can be made at all, for
    example when the requested solver is not installed.

    Examples
    --------
    >>> issubclass(SolverError, RuntimeError)
    True
    """


class MissingExtraError(BacklashMPCError, ImportError):
    """A feature needs a package of one of the optional extras, and it is not installed.

    The message is one line that names the package and the command that installs it. It is
    an :class:`ImportError` too (``name`` is the package).

    Parameters
    ----------
    feature : str
        What needs the package (``"backlash-mpc sweep"``, ``"LinearModel.to_control"``).
    package : str
        The package that is missing.
    extra : str
        The extra of ``pyproject.toml`` that installs it (``studies``, ``live``, ``control``).

    Examples
    --------
    >>> error = MissingExtraError("backlash-mpc sweep", "pyarrow", "studies")
    >>> print(error)
    backlash-mpc sweep needs pyarrow, which is not installed: pip install 'backlash-mpc[studies]'
    >>> isinstance(error, ImportError), error.name
    (True, 'pyarrow')
    """

    def __init__(self, feature: str, package: str, extra: str) -> None:
        self.feature = feature
        self.package = package
        self.extra = extra
        super().__init__(
            f"{feature} needs {package}, which is not installed: pip install 'backlash-mpc[{extra}]'",
            name=package,
        )


def _describe(value: object) -> str:
    """Short, readable description of a user-supplied value for error messages."""
    if isinstance(value, str) and value.startswith("<") and value.endswith(">"):
        return value[1:-1]  # already a description, e.g. "<shape 2 x 3>"
    if type(value).__module__ == "numpy" and hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        value = value.item()  # 1.5, not np.float64(1.5)
    text = repr(value)
    if len(text) > 80:
        text = text[:77] + "..."
    return text
