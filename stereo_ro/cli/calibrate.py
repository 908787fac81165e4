"""``stereo-ro calibrate``: a rig's extrinsics from the image pairs of a rig configuration."""

from __future__ import annotations

import click

from .options import (
    ProgressBar,
    jobs_option,
    opencv_line,
    overwrite_option,
    pose_lines,
    resume_option,
    run_pipeline,
    verbosity_options,
)
from .scheduler import scheduler_option


def describe(result):
    """Terminal lines: the pooled pose, its uncertainty, the pairs used and flagged."""
    lines = pose_lines(result)
    lines.append(f"pairs: {len(result['pairs_used'])} of {len(result['pairs'])} pooled, {result['inliers']} inlier "
                 f"rays, rms {result['rms_px']:.3g} px")
    if result.get("pairs_flagged"):
        lines.append(f"flagged (left out, see the warnings): {', '.join(f['name'] for f in result['pairs_flagged'])}")
    lines.append(opencv_line(result.get("opencv"), ", pooled matches"))
    lines.append(f"written: {', '.join(result['files'])} in {result['out_dir']} (pairs/ per pair)")
    return "\n".join(lines)


@click.command(short_help="Rig extrinsics from a folder of image pairs.")
@click.argument("config", type=click.Path())
@click.option("--out", "out_dir", type=click.Path(), default=None,
              help="Output folder (default: the folder of output.extrinsics, else <config name>_ro).")
@jobs_option
@scheduler_option
@resume_option
@overwrite_option
@verbosity_options
def calibrate(config, out_dir, jobs, scheduler, resume, overwrite, verbosity):
    """Estimate every image pair of the rig in CONFIG, then all pairs pooled into one R, t.

    The pairs share one pose: the inliers of every usable pair go into one weighted Horn
    solve; pairs that disagree with it (a chi-square test on their own residuals) are
    flagged and left out. OpenCV's findEssentialMat + recoverPose is run on each pair and
    on the pooled matches for comparison. Writes extrinsics.yml (pooled), result.json,
    report.html and pairs/<name>/ (each pair's own results).

    \b
    Example:
        stereo-ro calibrate rig.yaml --out calib --jobs 2
        stereo-ro calibrate rig.yaml --out calib --resume     # after an interruption

    Exit status: 0 success, 2 bad input, 3 no usable pair (result.json is still written).
    """
    from ..calibrate import calibrate_rig

    with ProgressBar(verbosity, "pairs") as bar:
        run_pipeline(lambda: calibrate_rig(config, out_dir, jobs=jobs, resume=resume, overwrite=overwrite,
                                           progress=bar, scheduler=scheduler), verbosity, describe)
