"""``offroad-data upgrade``: rewrite a dataset of an older format version in the current one."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import fail, overwrite_option
from offroad_data import OffroadDataError


@click.command()
@click.argument("src", type=click.Path(path_type=Path))
@click.option("--out", "dst", required=True, type=click.Path(path_type=Path),
              help="Dataset folder to write (SRC itself with --overwrite).")
@overwrite_option("a dataset already in --out")
def upgrade(src: Path, dst: Path, overwrite: bool) -> None:
    """Rewrite SRC, a dataset of an older format version, in the current one: the same
    scenes, values and shard names (docs/dataset.md, "Format versions")."""
    from offroad_data.dataset.upgrade import upgrade_dataset

    try:
        s = upgrade_dataset(src, dst, overwrite=overwrite)
    except OffroadDataError as err:
        fail(err)
    click.echo(f"upgraded {s['src']} (format version {s['from_version']}) to {s['out']} "
               f"(version {s['version']}): {s['scenes']} scenes in {s['shards']} shard(s)")
