"""Time how long the ``ipalm`` command takes before it does anything.

Each command below runs ``--repeats`` times as a fresh ``python -m ipalm`` process (the median
wall time is printed): ``--help``, a subcommand's ``--help`` and an argument error, which must
all answer within 0.3 s (they only build the argument parser), and ``ipalm --version``. Then
``python -X importtime -c "import ipalm.cli; ipalm.cli.build_parser()"`` lists the modules that
import costs most (cumulative microseconds), which shows what a command imports before it has
parsed its arguments; the store, the web stack and numpy must not be among them.

    python bench/cli_startup.py [--repeats 5] [--top 8]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

COMMANDS: tuple[tuple[str, ...], ...] = (
    ("--help",),
    ("--version",),
    ("serve", "--help"),
    ("store", "stats", "--help"),
    ("store", "stats", "--no-such-option"),
)
#: What ``--help`` and an argument error may take (seconds).
TARGET = 0.3


def wall_time(args: tuple[str, ...], repeats: int) -> float:
    """The median wall time of ``python -m ipalm ARGS`` over ``repeats`` runs."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "ipalm", *args], capture_output=True, check=False, timeout=60
        )
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def python_startup(repeats: int) -> float:
    """The median wall time of ``python -c pass``: what any command costs at least."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True, timeout=60)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def import_times(top: int) -> list[tuple[int, str]]:
    """The ``top`` costliest imports (cumulative microseconds, module) of the parser."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import ipalm.cli; ipalm.cli.build_parser()"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    rows: list[tuple[int, str]] = []
    for line in done.stderr.splitlines():
        parts = line.removeprefix("import time:").split("|")
        if len(parts) != 3 or not parts[1].strip().isdigit():
            continue
        rows.append((int(parts[1]), parts[2].strip()))
    return sorted(rows, reverse=True)[:top]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--top", type=int, default=8)
    args = parser.parse_args()
    print(f"python -c pass: {python_startup(args.repeats):.3f} s")
    slow = 0
    for command in COMMANDS:
        seconds = wall_time(command, args.repeats)
        mark = "" if seconds <= TARGET else f"  (over the {TARGET} s target)"
        slow += seconds > TARGET
        print(f"ipalm {' '.join(command)}: {seconds:.3f} s{mark}")
    print("costliest imports of `import ipalm.cli; build_parser()` (cumulative):")
    for micros, module in import_times(args.top):
        print(f"  {micros / 1000:7.1f} ms  {module}")
    return 1 if slow else 0


if __name__ == "__main__":
    sys.exit(main())
