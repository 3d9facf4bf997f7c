"""The ``hazebench`` command line: the only place that knows about paths, exit codes and
progress bars.

Every command parses its options, calls one library function and prints that result's own
summary. The commands live by what they work on: :mod:`~hazebench.cli.data` (protocols,
generate, verify, fetch-nyu, realism), :mod:`~hazebench.cli.scoring` (models, evaluate,
compare-flavours, merge, dehaze), :mod:`~hazebench.cli.boards` (leaderboard, compare, show,
plot, demo) and :mod:`~hazebench.cli.training` (experiment, train NAME); what they share is in
:mod:`~hazebench.cli._base`.

Errors raised by hazebench (``ValueError`` and its subclasses, ``OSError``) become one
clear line on stderr and exit code 2; ``--debug`` shows the full traceback instead.
Ctrl-C exits with 130 after cleaning up.
"""

from hazebench.cli import boards, data, scoring, training  # noqa: F401, E402 - each registers its commands
from hazebench.cli._base import main
from hazebench.cli.training import train

__all__ = ["main", "train"]
