"""``python -m hazebench.cli``: the same as the ``hazebench`` command."""

from hazebench.cli import main

main()
