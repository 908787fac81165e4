"""``stereo-ro solve``: relative orientation from a matches file."""

from __future__ import annotations

from pathlib import Path

import click

from .options import (
    baseline_option,
    image_size_option,
    image_sizes,
    intrinsics_files,
    intrinsics_option,
    out_option,
    overwrite_option,
    run_pipeline,
    seed_option,
    write_unusable_option,
    verbosity_options,
)


@click.command(short_help="Relative orientation from a matches file.")
@click.argument("matches", type=click.Path())
@intrinsics_option
@image_size_option
@out_option
@baseline_option
@overwrite_option
@write_unusable_option
@seed_option
@verbosity_options
def solve(matches, intrinsics, image_size, out_dir, baseline_mm, overwrite, write_unusable, seed, verbosity):
    """Estimate R, t of the right camera from MATCHES and write extrinsics.yml and result.json.

    MATCHES is a CSV with the header x_left,y_left,x_right,y_right (a score column is
    kept), four whitespace-separated columns, or an .npz with points_left and points_right.

    \b
    Examples:
        stereo-ro solve matches.csv --intrinsics intrinsics.yml --out run1 --baseline 12cm
        stereo-ro solve m.csv --intrinsics intrinsics.yml --image-size 752x480   # stereo_calib's file
        stereo-ro solve m.csv --intrinsics left.yaml --intrinsics right.yaml --baseline from-calibration

    Exit status: 0 success, 2 bad input, 3 a degenerate or failed estimate (e.g. a pure
    rotation; result.json is still written; extrinsics.yml only with --write-unusable).
    """
    from ..pipeline import solve_matches_file

    files, sizes = intrinsics_files(intrinsics), image_sizes(image_size)
    out = out_dir if out_dir is not None else str(Path(matches).with_suffix("")) + "_ro"
    run_pipeline(lambda: solve_matches_file(matches, files, out_dir=out, sizes=sizes, baseline_mm=baseline_mm, rng=seed,
                                            overwrite=overwrite, write_unusable=write_unusable), verbosity)
