"""The `serlfd` command line: collect-demos (alias collect), train, ablate, plot, runs, view."""

from __future__ import annotations

import sys

import typer

from serlfd_cli.errors import SerlfdError

app = typer.Typer(
    name="serlfd",
    help="Reproduce SERLfD (AAAI 2024): collect demonstrations, train, ablate and plot, every seed tracked.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _register() -> None:
    from serlfd_cli.collect import KEYMAP_HELP, collect_demos

    collect_help = "Record demonstrations by keyboard.\n\n" + KEYMAP_HELP
    app.command("collect-demos", help=collect_help)(collect_demos)
    app.command("collect", help="Alias of collect-demos.\n\n" + KEYMAP_HELP, hidden=False)(collect_demos)


_register()


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2, never a traceback."""
    try:
        app(standalone_mode=False)
    except SerlfdError as err:
        typer.echo(f"error: {err.line()}", err=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(1)
