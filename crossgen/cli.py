"""cli.py: the `crossgen` command line.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``main(args) -> int``; this file only registers them. Errors a user can fix
(bad input files, bad options) are printed as one line on stderr with a
non-zero exit code, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("crossgen.pipeline", "cross field, SDF mesh and quad mesh for a mesh or point cloud"),
    "eval": ("crossgen.evaluate", "angular error of a field on analytic shapes and shared meshes"),
    "bench": ("crossgen.bench", "per-stage timings; writes docs/BENCHMARKS.md rows"),
    "serve": ("service.cli", "start the REST API and its workers"),
    "worker": ("service.cli_worker", "start a worker process for the redis queue backend"),
    "generate": ("crossgen.generate", "generate a shape and its cross field from a sketch"),
}


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every importable subcommand."""
    parser = argparse.ArgumentParser(prog="crossgen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError:  # optional extra not installed or module not built yet
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def _version() -> str:
    from crossgen import __version__

    return f"crossgen {__version__}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "_main"):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._main(args) or 0)
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        sys.stderr.write(f"crossgen {args.command}: error: {_one_line(exc)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("crossgen: interrupted\n")
        return 130


def _one_line(exc: BaseException) -> str:
    text = str(exc) or exc.__class__.__name__
    return " ".join(text.split())


if __name__ == "__main__":
    raise SystemExit(main())
