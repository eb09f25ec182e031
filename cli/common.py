"""What every command of both CLIs shares: the failure report and the common options."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NoReturn

import click


def fail(err: Exception) -> NoReturn:
    """Report a library error as ``ERROR: ...`` on stderr and exit with code 1."""
    click.echo(f"ERROR: {err}", err=True)
    sys.exit(1)


def config_option(sections: str):
    """``--config FILE``: a TOML file whose named sections the command reads."""
    return click.option("--config", "config_file", type=click.Path(path_type=Path),
                        default=None, help=f"TOML file with {sections}.")


def overwrite_option(what: str):
    """``--overwrite``: replace what the command writes when it is already there."""
    return click.option("--overwrite", is_flag=True, help=f"Replace {what}.")


def labels_option(what: str):
    """``--labels detected|truth``: which obstacle masks a synthesized behaviour reads."""
    from offroad_data.choices import LABEL_SOURCES

    return click.option("--labels", type=click.Choice(LABEL_SOURCES), default=LABEL_SOURCES[0],
                        show_default=True, help=f"Obstacle masks {what}: detected, or the "
                                                "simulator's truth.")


quiet_option = click.option("--quiet", is_flag=True, help="No progress bar.")
