"""The floorloc command line: thin commands over the library, one module per group of commands.

* ``floor``: ``floor`` (a direct FEM solve) and ``bench`` (speed on this machine);
* ``runs``: ``simulate``, ``demo``, ``localize``; ``evaluate``: ``evaluate``;
* ``bench``: the hardware side: ``calibrate``, ``record``, ``live``, ``groundtruth``; ``fakeboard``: ``fake-board``;
* ``multi``: what ``simulate``, ``localize``, ``evaluate`` and ``demo`` do for several robots (they hand over);
* ``options``: what several commands share (option parsers, the default config, progress bars).

Each command parses, checks every path it will write (``floorloc.io.files.check_output_*``) before any
work, calls the library, and prints.  Every failure is one line on stderr per problem, ``error: ...``:

- a FloorlocError: exit status 1;
- a usage error (a bad option value, a missing option or argument, an unknown command): exit status 2,
  click's convention, with the same one-line form instead of click's usage block;
- an OSError or MemoryError that escaped the checks (a last line of defence): exit status 1.

A folder a command fills (``--out DIR``, ``--plot DIR``) is made if missing; the folder of a file it writes
(``--out FILE``) must exist.  A file option given a folder (or a folder option a file) is a usage error.
"""

from __future__ import annotations

import errno
import sys

import click

from floorloc import __version__
from floorloc.errors import FloorlocError
from floorloc.interrupts import EXIT_TERMINATED, terminated
from floorloc.progress import show_on_stderr as show_progress_on_stderr


class _Command(click.Command):
    """A command whose CONFIG file, when it cannot be read, is reported before a usage error.

    click checks a missing or bad option before the command runs, and a command checks its options before it
    reads CONFIG: ``floorloc floor nonexist.toml`` would say ``--load`` is missing, and a user would add it
    only to learn that the file does not exist.  On a usage error the CONFIG named on the command line is
    checked first (``floorloc.io.files.check_input_file``: it exists and is a file text can be read from).
    """

    def parse_args(self, ctx, args):
        given = list(args)
        try:
            return super().parse_args(ctx, args)
        except click.UsageError:
            _check_config(ctx.params.get("config") or self._config_in(ctx, given))
            raise

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except click.UsageError:
            _check_config(ctx.params.get("config"))
            raise

    def _config_in(self, ctx, args):
        """CONFIG as the command line gives it, when parsing stopped before it was processed; else None."""
        try:
            opts, _, _ = self.make_parser(ctx).parse_args(args=list(args))
        except click.UsageError:
            return None
        return opts.get("config")


def _check_config(config) -> None:
    """ConfigError (one line naming the file) when CONFIG is given and cannot be read."""
    from floorloc.config import check_config_file

    if isinstance(config, str) and config:
        check_config_file(config)


class _Group(click.Group):
    """Turns every failure into ``error: <line>`` on stderr (see the module docstring)."""

    command_class = _Command

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except FloorlocError as exc:
            for line in str(exc).splitlines():
                click.echo(f"error: {line}", err=True)
            ctx.exit(1)
        except MemoryError:
            click.echo("error: out of memory (the run is too large for this machine)", err=True)
            ctx.exit(1)
        except OSError as exc:
            if exc.errno == errno.EPIPE:  # stdout closed by a pager or `head`: click quiets it
                raise
            what = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"error: {what}{exc.strerror or exc}", err=True)
            ctx.exit(1)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.NoArgsIsHelpError as exc:  # bare `floorloc`: the help, as click shows it
            exc.show()
            code = exc.exit_code
        except click.ClickException as exc:
            message = " ".join(exc.format_message().split())
            click.echo(f"error: {message}", err=True)
            code = exc.exit_code
        except click.Abort as exc:
            if terminated(exc):  # SIGTERM where a command turns it into an exception (floorloc.interrupts)
                click.echo("error: stopped by SIGTERM", err=True)
                code = EXIT_TERMINATED
            else:
                click.echo("error: aborted", err=True)
                code = 1
        else:
            code = rv if isinstance(rv, int) else 0
        sys.exit(code)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="floorloc")
def cli():
    """Localize a mobile robot from load cells under the floor."""
    show_progress_on_stderr()  # a slow influence-field build says what it is doing


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="floorloc")


# The command modules register their commands on ``cli`` (they import it from here, so they come last).
from floorloc.cli import bench, design, evaluate, fakeboard, floor, runs, view  # noqa: E402, F401

__all__ = ["cli", "main"]
