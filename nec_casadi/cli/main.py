"""The ``nec`` command line.

Each subcommand lives in ``nec_casadi.cli.commands.<name>`` and provides
``add_arguments(parser)`` and ``run(args) -> int``.  Errors derived from
:class:`nec_casadi.errors.NecError` become one line on stderr and exit status 2;
Ctrl-C is one line and exit status 130 (outputs are written atomically, so no
partial file is left: nec_casadi.report.output).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# The problems are small (Hessians of 6m-7 <= 53 rows): multithreaded BLAS only adds
# overhead, and under load it can make one eigh 100x slower.  A user's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

COMMANDS = {
    "demo": "run a simulated scene end to end (8-point vs F_n vs the corrected estimator)",
    "simulate": "write a simulated Table 6.1 scene as a tracks file",
    "solve": "estimate the motion of a tracks file (the corrected estimator, or F_n with --estimator fn)",
    "compare": "normalized vs constrained (Ipopt) vs bundle adjustment on one tracks file",
    "derive": "regenerate (or --check) the SymPy derivations in derivations/out/",
    "codegen": "generate C code (kernels and a standalone Riemannian Newton solver)",
    "cache": "list, prune or clear the compiled C libraries (the build cache)",
    "reproduce": "reproduce the paper's Figures 6.2-6.4",
    "calibrate": "Zhang calibration from chessboard images",
    "track": "features (Harris + correlation, SIFT or ORB), LMedS and tracking (Section 7.1)",
    "run": "images -> tracks -> motion -> structure, with tables and figures",
    "bench": "benchmarks against OpenCV, PoseLib and pycolmap",
    "import-colmap": "a COLMAP sparse model (text, or binary with pycolmap) as a tracks file",
}


class NecArgumentParser(argparse.ArgumentParser):
    """argparse's parser whose usage errors are one line, ``nec <command>: error: <message>``,
    and exit status 2 (the usage is in ``--help``, which is unchanged).  The subcommand parsers
    are of this class too (add_subparsers uses the parent's class)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def build_parser() -> argparse.ArgumentParser:
    from nec_casadi.cli.help_format import DefaultsHelpFormatter, version

    parser = NecArgumentParser(
        prog="nec", formatter_class=DefaultsHelpFormatter,
        description="Optimal motion estimation from multiple images by the normalized epipolar "
        "constraint (Ma, Vidal, Hsu, Sastry 2001).",
    )
    parser.add_argument("--version", action="version", version=f"nec {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=NecArgumentParser)
    for name, help_text in COMMANDS.items():
        try:
            mod = importlib.import_module(f"nec_casadi.cli.commands.{name.replace('-', '_')}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("nec_casadi.cli.commands"):
                continue
            raise
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=DefaultsHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def one_line(exc: BaseException) -> str:
    """The message of an error on one line (newlines folded), never empty."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    from nec_casadi.errors import NecError

    try:
        parser = build_parser()  # imports every command: Ctrl-C here is an interrupt too
    except KeyboardInterrupt:
        print("nec: interrupted", file=sys.stderr)
        return 130
    args, extra = parser.parse_known_args(argv)
    if extra:  # as parse_args, but the message names the command (argparse: the top parser's)
        prog = f"nec {args.command}" if getattr(args, "command", None) else "nec"
        parser.exit(2, f"{prog}: error: unrecognized arguments: {' '.join(extra)}\n")
    if not getattr(args, "_run", None):  # no command: the usage is the error message (stderr, status 2)
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except NecError as exc:
        print(f"nec {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except RecursionError:
        print(f"nec {args.command}: error: input nested too deep", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"nec {args.command}: error: out of memory (input too large for this machine)", file=sys.stderr)
        return 2
    except BrokenPipeError:
        sys.stderr.close()  # output closed early (e.g. piped into head): not an error
        return 0
    except KeyboardInterrupt:
        print(f"nec {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
