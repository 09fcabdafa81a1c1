"""aircap code --out DIR: the code each command runs, one listing per command (DIR/<command>.txt).

The DVC stage `code` (dvc.yaml) runs this whenever a file of pipeline/ changes; every other
stage depends on its own command's listing, not on a list of modules written by hand, so a
stage reruns exactly when a module its command imports (pipeline.cache.codeprint: statically,
transitively, function-level imports too) or a data file those modules read (the templates,
the shipped profiles, the packaged defaults) changes. A listing that comes out with the same
bytes leaves its stage alone. Why one file per command and not the modules themselves: DVC
rewrites dvc.lock after every stage it runs, parsing and writing it whole in pure Python
(ruamel's round-trip mode, ~0.4 s for the 45 kB it was with ~200 module entries); one entry
per stage keeps it small (issue 29: a night's and a `dvc exp run`'s fixed cost).

Exit 0; 2 when the folder cannot be written. Imports nothing heavy (no pandas, numpy or scipy).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_OK, EXIT_FAILED = 0, 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for one <command>.txt listing per command of aircap")


def write_listings(out_dir: str | Path) -> list[Path]:
    """DIR/<name>.txt for every command module pipeline/stages/<name>.py (the command `aircap
    <name>` runs it: pipeline.cli.COMMANDS), each written atomically."""
    from pipeline.cache.codeprint import PACKAGE_DIR, code_listing
    from pipeline.formats.atomic import atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for src in sorted((PACKAGE_DIR / "stages").glob("*.py")):
        if src.name == "__init__.py":
            continue
        path = out / f"{src.stem}.txt"
        atomic_write_text(path, code_listing(f"pipeline.stages.{src.stem}"))
        written.append(path)
    return written


def run(args: argparse.Namespace) -> int:
    try:
        written = write_listings(args.out)
    except OSError as exc:
        print(f"aircap code: cannot write {args.out}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    print(f"aircap code: {len(written)} listing(s) -> {args.out}", file=sys.stderr)
    return EXIT_OK
