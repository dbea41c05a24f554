"""Command-line interface ``t4d``: the only place that parses flags, sets up logging and progress bars.

Each subcommand lives in ``transfer4d.commands.<name>`` as a click command named ``command``; add its module
name to ``COMMANDS`` to register it.
"""

from __future__ import annotations

import importlib
import logging
import sys

import click

from transfer4d import __version__
from transfer4d.errors import InputError

COMMANDS = ("info", "import", "synth", "track", "skeleton", "transfer", "run", "batch", "view", "demo", "bench")
#: Commands whose module name differs from the command's (``import`` is a Python keyword).
MODULES = {"import": "import_recording"}


class _Group(click.Group):
    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        return importlib.import_module(f"transfer4d.commands.{MODULES.get(name, name)}").command


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="t4d")
@click.option("-v", "--verbose", count=True, help="More log output (-v: info, one line per step; -vv: debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors (no warnings).")
def cli(verbose: int, quiet: bool) -> None:
    """transfer4d — motion capture from one depth camera, retargeted onto any mesh."""
    levels = {0: logging.WARNING, 1: logging.INFO}
    level = logging.ERROR if quiet else levels.get(verbose, logging.DEBUG)
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr, force=True
    )


def _one_line(message: str) -> str:
    return " ".join(part.strip() for part in message.splitlines() if part.strip())


def main(argv: list[str] | None = None) -> int:
    """Entry point: user mistakes (``InputError``) print one line and exit 2, never a traceback."""
    try:
        status = cli.main(args=argv, prog_name="t4d", standalone_mode=False)
        if isinstance(status, int) and status:  # a command's own exit status (click returns it here)
            return status
    except InputError as exc:
        click.echo(f"t4d: error: {exc}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("t4d: aborted", err=True)
        return 130
    except click.UsageError as exc:  # a bad flag, value or command: one line, and where the help is
        where = exc.ctx.command_path if exc.ctx is not None else "t4d"
        click.echo(f"t4d: error: {_one_line(exc.format_message())} (see '{where} --help')", err=True)
        return 2
    except click.ClickException as exc:
        click.echo(f"t4d: error: {_one_line(exc.format_message())}", err=True)
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
