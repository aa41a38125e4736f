"""The ``ipalm`` command run in this process (``ipalm.cli.main``), for tests of what a command
does rather than of the process that runs it; those run ``python -m ipalm.cli`` instead."""

from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from ipalm.cli import main


@dataclass(frozen=True)
class CliResult:
    """What a command returned and printed, as ``subprocess.CompletedProcess`` has it."""

    returncode: int
    stdout: str
    stderr: str


def run_ipalm(*args: str, cwd: Path | None = None, stdin: str = "") -> CliResult:
    """Run ``ipalm ARGS...`` in-process, in ``cwd`` if given, with ``stdin`` as its input."""
    out, err = io.StringIO(), io.StringIO()
    saved_stdin, saved_cwd = sys.stdin, os.getcwd()
    sys.stdin = io.StringIO(stdin)
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exit_:  # argparse's usage errors
                code = exit_.code if isinstance(exit_.code, int) else 1
    finally:
        sys.stdin = saved_stdin
        os.chdir(saved_cwd)
    return CliResult(code, out.getvalue(), err.getvalue())
