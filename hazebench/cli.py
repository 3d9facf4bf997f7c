"""The ``hazebench`` command line: the only place that knows about exit codes.

Errors raised by hazebench (``ValueError`` and its subclasses, ``OSError``) become one
clear line on stderr and exit code 2; ``--debug`` shows the full traceback instead.
"""

from __future__ import annotations

import sys

import click

from hazebench import __version__


class _Group(click.Group):
    """A click group that turns our errors into one line unless --debug was given."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (ValueError, OSError) as exc:
            if ctx.find_root().params.get("debug"):
                raise
            click.echo(f"hazebench: error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="hazebench")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
def main(debug: bool) -> None:
    """hazebench: synthetic hazy datasets and a benchmark for dehazing and depth in haze.

    Haze follows the atmospheric scattering model of Lee et al. (ICRA 2020),
    I = J t + alpha (1 - t) with t = exp(-beta d / max d); scores follow the exact
    definitions in docs/metrics.md.
    """


if __name__ == "__main__":  # pragma: no cover
    main()
