"""The ``drops`` command line. Every command that takes SEQ accepts a scene name (under $DROPS_SCENES or ./scenes)
or a path to a scene folder. User errors print one clear message and exit 2 (a traceback only with --debug).

One module per command group; a command parses its options and makes one call into the library:
:mod:`.run` (run, stage, status, params), :mod:`.prepare` (every ``prepare`` subcommand), :mod:`.results` (render,
export, view), :mod:`.batch` (batch, bench), :mod:`.store` (validate, gc); :mod:`.common` holds what they share
(the pipeline options, the Runner they make, logging set-up, options generated from a library dataclass)."""

from __future__ import annotations

import errno
import sys

import click

from drops_core.cli import batch, prepare, results, run, store
from drops_core.cli.common import setup_logging
from drops_core.errors import DropsError, SceneValidationError

_DEBUG = False


class _Cli(click.Group):
    def invoke(self, ctx):
        debug = _DEBUG or bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except SceneValidationError as e:
            if debug:
                raise
            click.echo(str(e), err=True)
            sys.exit(2)
        except DropsError as e:
            if debug:
                raise
            click.echo(f"error: {e}", err=True)
            sys.exit(2)
        except OSError as e:  # a full or read-only disk that no layer below named: still one line, exit 2
            from drops_core.io.checked import is_disk_full, os_write_error

            if debug or not (is_disk_full(e) or e.errno == errno.EROFS):
                raise
            click.echo(
                f"error: {os_write_error(e.filename or 'a file', e, 'DROPS_ARTIFACTS / DROPS_OUTPUTS')}", err=True
            )
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted: the running stage left nothing cached; re-run to resume", err=True)
            sys.exit(130)


@click.group(cls=_Cli)
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging.")
def cli(debug, verbose):
    """drops: 4D reconstruction of a moving object from a static pre-scan plus a monocular video."""
    setup_logging(verbose)


for _module in (run, prepare, results, batch, store):
    for _command in _module.COMMANDS:
        cli.add_command(_command)


def main(argv=None):  # console-script entry point
    """``--debug`` may stand anywhere on the command line. An interrupted command always ends (the watchdog of
    :mod:`drops_core.pipeline.watchdog`), so it never keeps a scene lock."""
    global _DEBUG
    try:
        from drops_core.pipeline import watchdog  # imports the pipeline package: Ctrl-C may land here too

        watchdog.install()
        argv = list(sys.argv[1:] if argv is None else argv)
        if "--debug" in argv:
            _DEBUG = True
            argv = [a for a in argv if a != "--debug"]
        cli.main(args=argv, prog_name="drops")
    except KeyboardInterrupt:
        if _DEBUG:
            raise
        print("drops: interrupted", file=sys.stderr)
        sys.exit(130)
