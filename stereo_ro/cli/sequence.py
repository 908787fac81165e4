"""``stereo-ro sequence``: frame-to-frame relative orientation of one moving camera."""

from __future__ import annotations

from pathlib import Path

import click

from .options import (
    RESUMABLE,
    ProgressBar,
    intrinsics_files,
    intrinsics_option,
    jobs_option,
    overwrite_option,
    resume_option,
    run_pipeline,
    seed_option,
    verbosity_options,
)
from .scheduler import scheduler_option


def describe(result):
    """Terminal lines: how many frame pairs, and a few rows of the table."""
    rows = result["rows"]
    lines = [f"status: {result['status']} ({result['message']})"]
    for r in rows[:5]:
        rot = "-" if r["rotation_deg"] is None else f"{r['rotation_deg']:.3f} deg"
        lines.append(f"{r['frame_a']} -> {r['frame_b']}: {r['status']}, rotation {rot}, inliers {r['inliers']}")
    if len(rows) > 5:
        lines.append(f"... {len(rows) - 5} more rows")
    lines.append(f"written: {', '.join(result['files'])} in {result['out_dir']}")
    return "\n".join(lines)


@click.command(short_help="Frame-to-frame motion of one camera.")
@click.argument("folder", type=click.Path())
@intrinsics_option
@click.option("--step", type=click.IntRange(1, None), default=1, show_default=True,
              help="Frame gap: frame i with frame i + STEP.")
@click.option("--out", "out_dir", type=click.Path(), default=None,
              help="Output folder (default: <folder>_ro beside the folder).")
@click.option("--detector", default="sift", show_default=True, help="Feature detector.")
@click.option("--max-features", type=click.IntRange(5, None), default=8000, show_default=True,
              help="Keypoints kept per image.")
@jobs_option
@scheduler_option
@resume_option
@overwrite_option
@seed_option
@verbosity_options
def sequence(folder, intrinsics, step, out_dir, detector, max_features, jobs, scheduler, resume, overwrite, seed,
             verbosity):
    """Relative orientation of each frame of FOLDER to the frame STEP later.

    The frames (in natural order of their names) are one camera moving: the paper's
    long-range motion case. Writes sequence.csv and sequence.json (one row per frame pair:
    status, rotation angle, q, t, uncertainties, inliers), result.json, report.html and
    pairs/<name>/. Each row's pose maps frame a to frame b: X_b = R @ X_a + t, |t| = 1.

    \b
    Example:
        stereo-ro sequence frames/ --intrinsics camera.yml --step 2 --out motion --jobs 2

    Exit status: 0 every pair usable, 2 bad input, 3 some pairs degenerate or failed
    (the table is still written, with their statuses), 4 cut short (--resume completes the run).
    """
    from ..calibrate import solve_sequence

    from ..urls import as_path, is_url

    # Outputs are local: a URL folder gives <its name>_ro in the current folder.
    default = as_path(folder).name + "_ro" if is_url(folder) else str(Path(folder.rstrip("/"))) + "_ro"
    out = out_dir if out_dir is not None else default
    features = {"detector": detector, "max_features": max_features}
    files = intrinsics_files(intrinsics, at_most=1)
    with ProgressBar(verbosity, "frame pairs") as bar:
        run_pipeline(lambda: solve_sequence(folder, files, out, step=step, features=features, seed=seed,
                                            jobs=jobs, resume=resume, overwrite=overwrite, progress=bar,
                                            scheduler=scheduler),
                     verbosity, describe, RESUMABLE)
