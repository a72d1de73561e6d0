"""The optional extras, and the one-line error when a feature's package is missing.

The core install (``pip install backlash-mpc``) holds what the controllers, ``simulate``
and ``reproduce`` need. The rest comes with an extra (see ``pyproject.toml``):

- ``studies``: ``dask``, ``distributed`` and ``pyarrow`` for ``backlash-mpc sweep``
  (and ``rich``, whose live progress bars the commands use when it is installed);
- ``live``: ``asyncua`` for ``serve-plant`` and ``control``;
- ``control``: python-control, for the conversions to and from its systems and time
  responses;
- ``all``: every one of them.

A feature calls :func:`require` (or :func:`import_extra`) before it needs the package, so
that a missing one is :class:`~backlash_mpc.errors.MissingExtraError`, one line that names
the install command, instead of a traceback from deep inside.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import MissingExtraError

#: The packages of each extra, by the module name they are imported under.
EXTRAS: dict[str, tuple[str, ...]] = {
    "studies": ("dask", "distributed", "pyarrow"),
    "live": ("asyncua",),
    "control": ("control",),
}
#: How a package is named in the error where its module name alone would not say it.
_NAMES = {"control": "python-control"}


def import_extra(module: str, extra: str, feature: str) -> ModuleType:
    """Import ``module`` (of the extra ``extra``), or raise the one-line error that says
    ``feature`` needs it and how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        raise MissingExtraError(feature, _NAMES.get(top, top), extra) from None


def require(extra: str, feature: str, *modules: str) -> None:
    """Check that the modules ``feature`` needs (default: every module of ``extra``) can be
    imported; the first that cannot raises :class:`~backlash_mpc.errors.MissingExtraError`."""
    for module in modules or EXTRAS[extra]:
        import_extra(module, extra, feature)


__all__ = ["EXTRAS", "import_extra", "require"]
