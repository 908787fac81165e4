"""``stereo-ro calibrate``: a rig's extrinsics from the image pairs of a rig configuration."""

from __future__ import annotations

import click

from .options import (
    RESUMABLE,
    ProgressBar,
    calibration_lines,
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
    lines = calibration_lines(result) + pose_lines(result)
    lines.append(f"pairs: {len(result['pairs_used'])} of {len(result['pairs'])} pooled, {result['inliers']} inlier "
                 f"rays, rms {result['rms_px']:.3g} px")
    if result.get("pairs_flagged"):
        lines.append(f"flagged (left out, see the warnings): {', '.join(f['name'] for f in result['pairs_flagged'])}")
    lines.append(opencv_line(result.get("opencv"), ", pooled matches"))
    lines.append(f"written: {', '.join(result['files'])} in {result['out_dir']} (pairs/ per pair)")
    return "\n".join(lines)


@click.command(short_help="Rig extrinsics from a folder of image pairs (or many rigs).")
@click.argument("configs", nargs=-1, required=True, type=click.Path())
@click.option("--out", "out_dir", type=click.Path(), default=None,
              help="Output folder (default: the folder of output.extrinsics, else <config name>_ro). With several "
                   "rigs (or a fleet file): required, one folder per rig inside it.")
@click.option("--previous", type=click.Path(), default=None,
              help="The previous calibration (extrinsics.yml) to report the drift against; with several rigs a "
                   "folder holding <rig>/extrinsics.yml (an earlier fleet run's --out).")
@jobs_option
@scheduler_option
@resume_option
@overwrite_option
@verbosity_options
def calibrate(configs, out_dir, previous, jobs, scheduler, resume, overwrite, verbosity):
    """Estimate every image pair of the rig in CONFIG, then all pairs pooled into one R, t.

    The pairs share one pose: the inliers of every usable pair go into one weighted Horn
    solve; pairs that disagree with it (a chi-square test on their own residuals) are
    flagged and left out. OpenCV's findEssentialMat + recoverPose is run on each pair and
    on the pooled matches for comparison. Writes extrinsics.yml (pooled), result.json,
    report.html and pairs/<name>/ (each pair's own results).

    Several CONFIGs (rigs/*.yaml) or a fleet file (version: 1, fleet: [configs]) calibrate
    every rig on one executor into OUT/<rig>/ and write OUT/fleet.csv and OUT/fleet.json: one
    row per rig with its status and its drift against --previous (degrees, and its
    significance when the previous file carries a covariance).

    \b
    Example:
        stereo-ro calibrate rig.yaml --out calib --jobs 2
        stereo-ro calibrate rig.yaml --out calib --resume     # after an interruption
        stereo-ro calibrate rigs/*.yaml --out today --previous yesterday --scheduler tcp://head:8786

    Exit status: 0 success, 2 bad input, 3 no usable pair (result.json is still written), 4 cut short
    (a worker killed, a full disk: --resume completes the run); with several rigs the worst rig's.
    README lists them all.
    """
    from ..calibrate import calibrate_rig
    from ..fleet import is_fleet_file

    if len(configs) == 1 and not is_fleet_file(configs[0]):
        with ProgressBar(verbosity, "pairs") as bar:
            result = run_pipeline(lambda: calibrate_rig(configs[0], out_dir, jobs=jobs, resume=resume,
                                                        overwrite=overwrite, progress=bar, scheduler=scheduler),
                                  verbosity, describe, RESUMABLE)
        if previous is not None and verbosity >= 0:
            click.echo(drift_line(result, previous))
        return
    if out_dir is None:
        raise click.UsageError("--out is required with several rigs or a fleet file")
    with ProgressBar(verbosity, "pairs") as bar:
        record = run_pipeline(lambda: _fleet(configs, out_dir, previous, jobs, scheduler, resume, overwrite, bar),
                              verbosity, describe_fleet, RESUMABLE)
    if record["exit"]:
        click.echo(f"stereo-ro: {record['message']} (see {record['out_dir']}/fleet.csv)", err=True)
        raise SystemExit(record["exit"])


def _fleet(configs, out_dir, previous, jobs, scheduler, resume, overwrite, progress):
    from ..fleet import calibrate_fleet, is_fleet_file, load_fleet

    entries = []
    for c in configs:
        entries += load_fleet(c) if is_fleet_file(c) else [(c, None)]
    record = calibrate_fleet(entries, out_dir, previous=previous, jobs=jobs, scheduler=scheduler, resume=resume,
                             overwrite=overwrite, progress=progress)
    return dict(record, fleet_status=record["status"], status="ok")  # the table is printed whatever the rigs did


def describe_fleet(record):
    from ..fleet import summary_lines

    return "\n".join(summary_lines(record))


def drift_line(result, previous):
    """One line: the pooled pose's drift against a previous calibration file."""
    from ..fleet import drift
    from ..io import read_extrinsics

    try:
        d = drift(result["R"], result["t"], result.get("covariance"), read_extrinsics(previous))
    except Exception as exc:  # noqa: BLE001  (the calibration is written; the comparison is extra)
        return f"drift: previous calibration {previous} not compared ({' '.join(str(exc).split())})"
    sig = "" if d["chi2"] is None else f", chi-square {d['chi2']:.3g} (5 dof, p = {d['p_value']:.3g})"
    return f"drift against {previous}: rotation {d['rotation_deg']:.4f} deg, baseline {d['baseline_deg']:.4f} deg{sig}"
