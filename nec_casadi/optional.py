"""Optional dependencies: checked before any work starts, with the extra that installs them.

Each command that needs matplotlib, pycolmap, poselib or dask calls :func:`require`
(or :func:`require_all`) first, so a missing package ends the command at once with
exit status 2 and the ``pip install`` line, instead of a traceback after the work.

References: none (packaging).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from nec_casadi.errors import InputError

# module -> the extra of pyproject.toml that installs it
EXTRAS: dict[str, str] = {
    "matplotlib": "plots",
    "pycolmap": "colmap",
    "poselib": "bench",
    "dask": "dask",
    "distributed": "dask",
}


class MissingDependencyError(InputError):
    """An optional package that the requested work needs is not installed."""


def require(module: str, extra: str | None = None, purpose: str = "this command") -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the pip extra."""
    try:
        return importlib.import_module(module)
    except ImportError:
        extra = extra or EXTRAS.get(module.split(".")[0], "all")
        raise MissingDependencyError(
            f"{purpose} needs {module.split('.')[0]}, which is not installed "
            f"(pip install 'nec-casadi[{extra}]')"
        ) from None


def require_all(modules: list[str], purpose: str) -> None:
    """:func:`require` each module, in order."""
    for name in modules:
        require(name, None, purpose)
