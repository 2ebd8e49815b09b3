"""The ``ganhead`` command. Each sub-command group lives in its own module here.

Exit codes: 0 success; 1 the work ran but something failed; 2 bad usage or bad input. User
errors print one line (file, field, what was expected); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import errno
import re
import sys

import typer

from pipeline.cli import animate, bench, build, config_cmd, data, head, review, run, sample, stages, train, validate
from pipeline.cli import eval as eval_cli
from pipeline.cli._common import state
from pipeline.errors import UserError, WorkFailed

app = typer.Typer(
    name="ganhead",
    help="GANHead head avatars to production assets: sample or fit, build, export USD/glTF, validate.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors.")) -> None:
    state.debug = debug


app.add_typer(run.app)
app.add_typer(config_cmd.app, name="config")
app.add_typer(head.app, name="head")
app.add_typer(data.app, name="data")
app.add_typer(bench.app, name="bench")
app.add_typer(validate.app)
app.add_typer(animate.app)
app.add_typer(stages.app, name="stages")
app.add_typer(train.app)
app.add_typer(sample.app)
app.add_typer(build.app)
app.add_typer(eval_cli.app, name="eval")
app.add_typer(review.app)


_WRITE_ERRNOS = (
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.ENOSPC,
    errno.EDQUOT,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.EEXIST,
)
_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]+\.tmp[^/]*$")


def _destination(path: str) -> str:
    """The file a temporary name (`pipeline.atomic`) stands for, else ``path`` itself."""
    parent, _, name = path.rpartition("/")
    match = _TEMP_NAME.match(name)
    return f"{parent}/{match['name']}" if match and parent else path


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    debug = "--debug" in (argv if argv is not None else sys.argv[1:])
    try:
        app(args=argv, standalone_mode=False)
    except (UserError, WorkFailed) as err:
        if debug:
            raise
        typer.echo(f"error: {err.message}", err=True)
        return err.exit_code
    except OSError as err:
        # a file the command had to write could not be: no permission, read-only, a full disk
        if debug or err.errno not in _WRITE_ERRNOS:
            raise
        where = _destination(str(err.filename)) if err.filename else "output"
        hint = " (the disk is full)" if err.errno in (errno.ENOSPC, errno.EDQUOT) else ""
        typer.echo(f"error: {where}: {err.strerror}{hint}", err=True)
        return 2
    except MemoryError:
        if debug:
            raise
        typer.echo("error: out of memory (an input asks for more memory than there is; --debug shows where)", err=True)
        return 2
    except typer.Exit as ex:
        return int(ex.exit_code or 0)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("aborted", err=True)
        return 130
    except typer.TyperException as err:
        # click's usage errors (vendored by typer): unknown command, bad option value, ...
        show = getattr(err, "show", None)
        if show is None:
            raise
        show()
        return int(getattr(err, "exit_code", 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
