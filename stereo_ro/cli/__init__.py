"""The ``stereo-ro`` command line: parses options and calls the library, nothing more."""

from __future__ import annotations

import click

from .. import __version__
from ..scene import SCENE_KINDS


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="stereo-ro")
def main():
    """Relative orientation of two cameras with Horn's unit-quaternion method."""


@main.command()
@click.option("--kind", type=click.Choice(SCENE_KINDS), default="general", show_default=True,
              help="Synthetic scene kind.")
@click.option("--n", "n", type=click.IntRange(5, None), default=500, show_default=True, help="Ray pairs.")
@click.option("--sigma-px", type=click.FloatRange(0.0, None), default=1.0, show_default=True,
              help="Pixel noise, standard deviation per coordinate.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the scene and the starts.")
def demo(kind, n, sigma_px, seed):
    """Solve a seeded synthetic scene and print the result against its truth.

    Example: stereo-ro demo --kind narrow_field --n 1000 --sigma-px 0.5
    """
    from ..demo import synthetic_demo

    click.echo(synthetic_demo(kind=kind, n=n, sigma_px=sigma_px, seed=seed))


from .pair import pair
from .solve import solve

main.add_command(solve)
main.add_command(pair)
