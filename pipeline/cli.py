"""The `aircap` command line. Each subcommand lives in its own module under pipeline.stages,
which provides `add_arguments(parser)` and `run(args) -> int`.

Exit status for every command: 0 all good; 1 ran, but some input files were rejected or only
partly recovered; 2 could not run (bad parameters, unreadable inputs, a lock held, disk full).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from pipeline import __version__
from pipeline.errors import AircapError

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("pipeline.stages.simulate", "run the paper's model as a virtual rig; write MCAP logs"),
    "emulate": ("pipeline.stages.emulate", "write the synthetic sample logs shipped in raw/"),
    "ingest": ("pipeline.stages.ingest", "read rig logs (MCAP, PLC CSV) into validated runs + inventory"),
    "fit": ("pipeline.stages.fit", "first-order fits of step runs; knee of tau_c(p_r0) and C_re"),
    "kinematics": ("pipeline.stages.kinematics", "velocity, strokes and stick-slip of every run"),
    "analyze": ("pipeline.stages.analyze", "ingest, kinematics and fits on any logs, outside DVC"),
    "validate": ("pipeline.stages.validate", "simulation vs experiment vs the paper; model calibration"),
    "report": ("pipeline.stages.report", "HTML and PDF report for reviewers, from one template"),
    "nightly": ("pipeline.stages.nightly", "scheduled job: drop folder -> raw/, dvc repro, trends, summary"),
    "code": ("pipeline.stages.code", "the code each command runs, one listing per command (DVC stage code)"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; the module of a command is imported only when it is `only` (or all if None).

    Importing every command (scipy, lmfit, matplotlib, WeasyPrint, ...) costs seconds, so
    `aircap ingest` does not pay for the report's imports.
    """
    parser = argparse.ArgumentParser(prog="aircap", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="Exit status: 0 all good, 1 some files rejected or "
                                            "partly recovered, 2 could not run.")
    parser.add_argument("--version", action="version", version=f"aircap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=module.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    import os

    from pipeline.memtune import allocator_env

    os.environ.update(allocator_env(os.environ))   # for the processes it starts (memtune.py)
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else "")
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_FAILED
    from pipeline.formats.safetext import printable

    try:
        return int(args._run(args))
    except AircapError as exc:
        print(f"aircap {args.command}: error: {printable(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:
        print(f"aircap {args.command}: error: {printable(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"aircap {args.command}: interrupted", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # a bug: never 1 ("some files rejected"); traceback in a file
        print(f"aircap {args.command}: internal error: {_crash(args.command, exc)}",
              file=sys.stderr)
        return EXIT_FAILED


def _crash(command: str, exc: Exception) -> str:
    """One line for an unexpected exception; its traceback goes to a log file it names."""
    import tempfile
    import time
    import traceback

    from pipeline.nightly.job import one_line

    text = "".join(traceback.format_exception(exc))
    try:
        fd, path = tempfile.mkstemp(suffix="-crash.log",
                                    prefix=f"aircap-{command}-{time.strftime('%Y%m%dT%H%M%S')}-")
        with open(fd, "w", encoding="utf-8", errors="backslashreplace") as fh:
            fh.write(text)
    except OSError as err:
        print(text, file=sys.stderr, end="")
        path = f"not written ({err}), printed above"
    return f"{one_line(exc)} (a bug in aircap, not in the input; traceback: {path})"
