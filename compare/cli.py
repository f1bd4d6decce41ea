"""``us-compare``: the comparison harness on the command line.

Here are the command group, its exit statuses and the error handling; the commands are in
:mod:`compare.cli_commands`, their options in :mod:`compare.cli_options`. The settings are
checked, and the run carried out, by :mod:`compare.harness`, the report written by
:mod:`compare.report`.

Subcommands:

- ``us-compare run``: run the methods over a scenario set (default: the built-in synthetic
  suite) and write the report (``./report`` by default);
- ``us-compare train``: fit a short-term predictor on a data set's windows and write it to a
  file, which ``us-compare run --predictor FILE`` then uses;
- ``us-compare report``: re-render the report from the results of a run;
- ``us-compare export``: write the windows a model predicts on (:mod:`compare.export`), to be
  given back as ``run --model`` (:mod:`compare.model_file`);
- ``us-compare list``: the methods (plug-ins included), the joint back-ends installed and the
  data formats.

An error names the option it is about (``--horizons[0]: must be multiples of 0.1 s …``) and
is found before anything in the output folder changes (``--fresh`` included).

Exit status: 0 when the report is written and some result succeeded, 1 when nothing succeeded
or work was lost (a crashed worker; run again to resume), 2 for bad arguments (one line on
stderr, no traceback), 130 when interrupted by Ctrl-C, at once, whatever solver runs, with the
parts written kept (run again to resume).

The console script ``us-compare`` is :func:`main`; ``python -m compare`` is the same.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import click

from compare.cli_commands import (  # the command functions, re-exported
    COMMANDS,
    export_command,
    list_command,
    report_command,
    run_command,
    train_command,
)
from compare.cli_options import PROG
from us_core.errors import InputError, StitchError

__all__ = [
    "cli",
    "export_command",
    "list_command",
    "main",
    "report_command",
    "run_command",
    "train_command",
]


def _fail(message: str) -> None:
    click.echo(f"{PROG}: error: {message}", err=True)


@click.group(
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
    epilog="Exit status: 0 report written, 1 nothing succeeded or work lost (run again to "
    "resume), 2 bad arguments, 130 interrupted (run again to resume).",
)
@click.version_option(package_name="us-stitch", prog_name=PROG)
def cli() -> None:
    """Compare uncertainty-aware stitching with its baselines and the joint program.

    Accuracy (cross-track error) and latency of the paper's method (Yalamanchi et al., IEEE IV
    2020), its baselines and the joint program of the formulations package, in one report.
    """


for _command in COMMANDS:
    cli.add_command(_command)


def _option_names() -> dict[str, str]:
    """Parameter name → its long option (``"sample_distance"`` → ``"--sample-distance"``)."""
    out: dict[str, str] = {}
    for command in cli.commands.values():
        for param in command.params:
            if isinstance(param, click.Option) and param.name:
                out.setdefault(param.name, max(param.opts, key=len))
    out.setdefault("threads_per_worker", "--threads-per-worker")
    return out


def _with_option(e: InputError) -> str:
    """The error's text, naming the command-line option where its argument is one."""
    text = str(e)
    option = _option_names().get(e.argument)
    if option is not None and text.startswith(e.argument):
        return option + text[len(e.argument) :]
    return text


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (the console script's entry point)."""
    from compare.harness import HarnessError

    try:
        rv = cli.main(
            args=list(argv) if argv is not None else None, prog_name=PROG, standalone_mode=False
        )
    except click.exceptions.Exit as e:
        return int(e.exit_code)
    except (click.Abort, KeyboardInterrupt):
        _fail("interrupted; the results on disk are kept: run the same command again to resume")
        return 130
    except click.ClickException as e:
        _fail(e.format_message().replace("\n", " "))
        return int(e.exit_code) if e.exit_code else 2
    except HarnessError as e:
        _fail(str(e))
        return 1
    except InputError as e:
        _fail(_with_option(e).replace("\n", " "))
        return 2
    except (StitchError, FileNotFoundError, NotADirectoryError) as e:
        _fail(str(e).replace("\n", " "))
        return 2
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
