"""``offroad-irl``: train, evaluate and plan with deep MaxEnt IRL cost functions."""

from __future__ import annotations

import click

from offroad_irl import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="offroad-irl")
def main() -> None:
    """Deep maximum-entropy IRL with vehicle kinematics (RL ConvNet and Svf ConvNet).

    The train, eval and plan commands are not in this release yet; see the README.
    """


if __name__ == "__main__":
    main()
