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
@click.option("--out", "out_dir", type=click.Path(), default="stereo_ro_demo", show_default=True,
              help="Where the sample rig's results go (replaced if present).")
@click.option("--synthetic", is_flag=True, help="Solve a synthetic scene of rays instead (no images).")
@click.option("--kind", type=click.Choice(SCENE_KINDS), default="general", show_default=True,
              help="With --synthetic: the scene kind.")
@click.option("--n", "n", type=click.IntRange(5, None), default=500, show_default=True,
              help="With --synthetic: ray pairs.")
@click.option("--sigma-px", type=click.FloatRange(0.0, None), default=1.0, show_default=True,
              help="With --synthetic: pixel noise, standard deviation per coordinate.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the starts (and the scene).")
def demo(out_dir, synthetic, kind, n, sigma_px, seed):
    """Calibrate the shipped sample rig and print the result against its truth.

    `stereo-ro calibrate` on stereo_ro/sample_data/rig.yaml (three image pairs rendered by
    scripts/make_sample_data.py): SIFT matching, rays from both cameras, the robust Horn
    solve of each pair, the pooled solve, the OpenCV comparison, extrinsics.yml,
    result.json and report.html.

    Examples: stereo-ro demo --out /tmp/demo
              stereo-ro demo --synthetic --kind narrow_field --n 1000 --sigma-px 0.5
    """
    from ..demo import describe_sample, sample_demo, synthetic_demo

    if synthetic:
        click.echo(synthetic_demo(kind=kind, n=n, sigma_px=sigma_px, seed=seed))
    else:
        from .options import run_pipeline

        run_pipeline(lambda: sample_demo(out_dir, seed=seed), 0, describe=describe_sample)


from .calibrate import calibrate
from .pair import pair
from .sequence import sequence
from .solve import solve

main.add_command(calibrate)
main.add_command(pair)
main.add_command(sequence)
main.add_command(solve)
