"""The ``stereo-ro`` command line: parses options and calls the library, nothing more."""

from __future__ import annotations

import math
import signal
import threading

import click

from .. import __version__
from ..errors import ExitCode, Terminated
from ..scene import SCENE_KINDS


def _raise_terminated(signum, frame):
    raise Terminated()


class StereoRo(click.Group):
    """The command group: usage errors as one line (exit 2), SIGTERM handled as Ctrl-C is.

    Click prints a usage error as four lines (Usage, Try, a blank, Error); a script that reads
    the first line of stderr, and a person, want the problem: ``stereo-ro: error: <problem>``.
    """

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, _raise_terminated)
        try:
            try:
                rv = super().main(args, prog_name or "stereo-ro", complete_var, standalone_mode=False, **extra)
            except click.exceptions.NoArgsIsHelpError as exc:  # bare "stereo-ro" or "stereo-ro pair"
                click.echo(exc.ctx.get_help() if exc.ctx is not None else str(exc), err=True)
                rv = int(ExitCode.BAD_INPUT)
            except click.ClickException as exc:
                text = " ".join(exc.format_message().split())
                ctx = getattr(exc, "ctx", None)
                where = ctx.command_path if ctx is not None else "stereo-ro"
                click.echo(f"stereo-ro: error: {text} (see {where} --help)", err=True)
                rv = int(ExitCode.BAD_INPUT)
            except click.exceptions.Abort:  # Ctrl-C or EOF at a prompt, before any work
                click.echo("stereo-ro: interrupted; nothing was written", err=True)
                rv = int(ExitCode.SIGINT)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
        if not standalone_mode:
            return rv
        raise SystemExit(rv if isinstance(rv, int) else 0)


class FiniteFloat(click.FloatRange):
    """A float in a range that is also finite (click's FloatRange lets ``nan`` through)."""

    def convert(self, value, param, ctx):
        v = super().convert(value, param, ctx)
        if not math.isfinite(v):
            self.fail(f"expected a finite number, got {value!r}", param, ctx)
        return v


@click.group(cls=StereoRo, context_settings={"help_option_names": ["-h", "--help"]})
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
@click.option("--sigma-px", type=FiniteFloat(0.0, None), default=1.0, show_default=True,
              help="With --synthetic: pixel noise, standard deviation per coordinate.")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True,
              help="Seed of the starts (and the scene).")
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
    from .options import guarded, run_pipeline

    if synthetic:
        click.echo(guarded(lambda: synthetic_demo(kind=kind, n=n, sigma_px=sigma_px, seed=seed), 0))
    else:
        run_pipeline(lambda: sample_demo(out_dir, seed=seed), 0, describe=describe_sample,
                     interrupted="run it again to start over")


from .calibrate import calibrate
from .pair import pair
from .sequence import sequence
from .solve import solve

main.add_command(calibrate)
main.add_command(pair)
main.add_command(sequence)
main.add_command(solve)
