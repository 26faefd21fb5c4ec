"""Whole runs of a few variants in alternating fresh processes (variant 1, variant 2, variant 1, ...),
each a child that prints one ``RESULT v1 v2 ...`` line: no compiled program or warmed cache shared,
and the machine's drift spread over all variants alike."""
from __future__ import annotations

import subprocess


def alternating_runs(rounds: int, commands: dict):
    """Yield (round, label, values: list of str) for ``rounds`` rounds of the ``commands``
    (label -> argv), each run in a fresh process in turn; the values are its RESULT line's."""
    for r in range(rounds):
        for label, cmd in commands.items():
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
            yield r, label, next(line for line in out.splitlines() if line.startswith("RESULT")).split()[1:]
