"""One help formatter for every ``nec`` parser: each option's help states its default.

An option whose help text does not already say ``default`` gets ``(default: X)``
appended when it has a default other than None (flags, default off, are left as
they are).  Choices are listed by argparse itself in the option's metavar
(``--backend {python,c}``).

References: none (command line conventions).
"""

from __future__ import annotations

import argparse
import re
from importlib import metadata


def default_text(default) -> str:
    """How a default is written in help: 1e-09 as 1e-9, lists comma-separated."""
    if isinstance(default, float):
        return re.sub(r"e([+-])0*(\d)", lambda mo: "e" + mo.group(1).replace("+", "") + mo.group(2),
                      f"{default:g}")
    if isinstance(default, (list, tuple)):
        return ",".join(default_text(d) for d in default)
    return str(default)


def states_default(text: str, default) -> bool:
    """True when ``text`` already says ``default X`` / ``default: X`` for this default."""
    d = re.escape(default_text(default))
    return re.search(rf"default:?\s*{d}\b", text) is not None or "%(default)" in text


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, plus ``(default: X)`` where the help does not state it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if not action.option_strings or action.nargs == 0:  # positionals and flags
            return text
        if action.default is None or action.default is argparse.SUPPRESS:
            return text
        if states_default(text, action.default):
            return text
        return f"{text} (default: {default_text(action.default).replace('%', '%%')})"


def version() -> str:
    """The installed distribution's version, else the package's ``__version__``."""
    try:
        return metadata.version("nec-casadi")
    except metadata.PackageNotFoundError:
        from nec_casadi import __version__

        return __version__
