"""``pointfusion`` command line: ``train``, ``eval``, ``predict``, ``bench``, ``info``.

Also ``python -m pointfusion ...`` (which ``torchrun -m pointfusion train ...`` uses). Run ``pointfusion CMD -h``
for each command's options. A failure prints one line, ``pointfusion CMD: error: --ARG VALUE: what is wrong``, and
exits with status 2 for a usage error (a bad or missing argument, a path that is not there), 1 for a data error
(a corrupt or inconsistent file, a checkpoint that does not load) and 130 after Ctrl-C (``POINTFUSION_DEBUG=1``
shows the traceback instead). Arguments are checked before any expensive work (loading the model, inference).

Imports are lazy: torch, numpy and the model load only in the command that needs them.

Layout: this module holds ``main`` (error classification, exit statuses, warnings as one line), the top-level parser
and the small ``bench`` and ``info`` commands; each larger subcommand has its options and its code in its own
module (:mod:`.cli_train`, :mod:`.cli_eval`, :mod:`.cli_predict`), and the argument checks they share are in
:mod:`.cli_args`.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import List, Optional

# EXIT_USAGE, _DEFAULT_MAX_SIDE and the command functions are re-exported: cli.X keeps naming them
from .cli_args import EXIT_DATA, EXIT_INTERRUPTED, EXIT_USAGE, DataError, UsageError  # noqa: F401
from .cli_eval import _eval, add_eval_parser  # noqa: F401
from .cli_predict import _DEFAULT_MAX_SIDE, _predict, add_predict_parser  # noqa: F401
from .cli_train import _train, add_train_parser  # noqa: F401

__all__ = ["main", "build_parser", "UsageError", "DataError"]


# ---- bench / info ----------------------------------------------------------------------------------------------
def _bench(args) -> int:
    root = Path(__file__).resolve().parent.parent / "benchmarks"
    if not root.is_dir():
        raise FileNotFoundError(f"pointfusion bench: {root} not found: the benchmarks are part of the source tree "
                                "(git clone), not of the installed package")
    scripts = sorted(root.glob("bench_*.py"))
    available = [s.stem[len("bench_"):] for s in scripts]
    names = args.names or available
    unknown = sorted(set(names) - set(available))
    if unknown:
        raise ValueError(f"pointfusion bench: unknown benchmark(s) {unknown}; available: {available}")
    extra = args.extra
    status = 0
    for name in names:
        cmd = [sys.executable, str(root / f"bench_{name}.py")] + extra
        print(f"pointfusion bench: {' '.join(cmd)}", flush=True)
        status = subprocess.call(cmd, cwd=root) or status
    return status


def _info(args) -> int:
    import pointfusion
    print(json.dumps(pointfusion.info(), indent=1))
    return 0


# ---- parser ----------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pointfusion", description="Dense metric depth from one RGB image and sparse "
                                 "3D points (Point-Fusion, ICCV 2021).")
    ap.add_argument("--version", action="version", version=f"pointfusion {_version()}")
    sub = ap.add_subparsers(dest="command", required=True)

    add_train_parser(sub)
    add_eval_parser(sub)
    add_predict_parser(sub)

    b = sub.add_parser("bench", help="run the op benchmarks (benchmarks/bench_*.py)")
    b.add_argument("names", nargs="*", help="benchmarks to run, e.g. knn (default all); other options, e.g. "
                                            "--device cpu, are passed to the scripts")
    b.set_defaults(func=_bench)

    i = sub.add_parser("info", help="built backends, CUDA architectures, versions")
    i.set_defaults(func=_info)
    return ap


_VALUE_OPTIONS = ("--intrinsics", "--depth-intrinsics")


def _version() -> str:
    from . import __version__
    return __version__


def _join_negative_values(argv: List[str]) -> List[str]:
    """``--intrinsics -585,...`` -> ``--intrinsics=-585,...`` (argparse would take the value for an option)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _VALUE_OPTIONS and i + 1 < len(argv) and re.match(r"^-[0-9.]", argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _one_line(msg: str, cmd: str) -> str:
    own = f"pointfusion {cmd}: "
    msg = msg[len(own):] if msg.startswith(own) else msg
    return " ".join(msg.split())


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of the ``pointfusion`` script; returns the exit status (0 done, 1 data error, 2 usage error,
    130 interrupted)."""
    import warnings

    parser = build_parser()
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "bench":  # only bench passes options through (to the benchmark scripts)
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra = extra
    debug = bool(os.environ.get("POINTFUSION_DEBUG"))

    def show(message, category, filename, lineno, file=None, line=None):  # warnings as one line each
        print(f"pointfusion {args.command}: warning: {_one_line(str(message), args.command)}", file=sys.stderr)

    old_show = warnings.showwarning
    warnings.showwarning = show
    try:
        return args.func(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"pointfusion {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001 - classified below; anything else is a bug and keeps its traceback
        from .checkpoint import CheckpointError
        from .data import DataFormatError

        if debug:
            raise
        if isinstance(e, (DataError, DataFormatError, CheckpointError, ImportError)):
            code = EXIT_DATA
        elif isinstance(e, (UsageError, ValueError, FileNotFoundError)):
            code = EXIT_USAGE
        elif isinstance(e, (OSError, MemoryError)):
            code = EXIT_DATA
        else:
            raise
        print(f"pointfusion {args.command}: error: {_one_line(str(e), args.command)}", file=sys.stderr)
        return code
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":
    sys.exit(main())
