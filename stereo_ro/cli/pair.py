"""``stereo-ro pair``: relative orientation from two images (features matched here)."""

from __future__ import annotations

from pathlib import Path

import click

from .options import (
    baseline_option,
    intrinsics_files,
    intrinsics_option,
    out_option,
    overwrite_option,
    run_pipeline,
    seed_option,
    write_unusable_option,
    verbosity_options,
)


@click.command(short_help="Relative orientation from two images.")
@click.argument("left", type=click.Path())
@click.argument("right", type=click.Path())
@intrinsics_option
@out_option
@baseline_option
@click.option("--detector", default="sift", show_default=True,
              help="Feature detector (stereo_ro.features.available_detectors()).")
@click.option("--max-features", type=click.IntRange(5, None), default=8000, show_default=True,
              help="Keypoints kept per image.")
@overwrite_option
@write_unusable_option
@seed_option
@verbosity_options
def pair(left, right, intrinsics, out_dir, baseline_mm, detector, max_features, overwrite, write_unusable, seed,
         verbosity):
    """Match LEFT and RIGHT, estimate R, t and write extrinsics.yml and result.json.

    The image sizes complete calibration files that have none and are checked against
    those that have one.

    \b
    Examples:
        stereo-ro pair left.png right.png --intrinsics intrinsics.yml --baseline 120mm --out run1
        stereo-ro pair l.png r.png --intrinsics left.yaml --intrinsics right.yaml --baseline from-calibration

    Exit status: 0 success, 2 bad input, 3 a degenerate or failed estimate (result.json
    is still written; extrinsics.yml only with --write-unusable).
    """
    from ..pipeline import solve_pair

    from ..urls import as_path, is_url

    # Outputs are local: a URL left image gives <its stem>_ro in the current folder.
    default = as_path(left).stem + "_ro" if is_url(left) else str(Path(left).with_suffix("")) + "_ro"
    out = out_dir if out_dir is not None else default
    files = intrinsics_files(intrinsics)
    run_pipeline(lambda: solve_pair(left, right, files, out_dir=out, detector=detector,
                                    max_features=max_features, baseline_mm=baseline_mm, rng=seed,
                                    overwrite=overwrite, write_unusable=write_unusable), verbosity)
