"""Options shared by the ``stereo-ro`` commands, and the one place that turns errors into exit codes.

The exit statuses are :class:`stereo_ro.errors.ExitCode` (README, "Exit status"): 0 success; 2 bad
input (one line ``stereo-ro: error: <file>: <problem>`` on stderr, the traceback only with ``-v``);
3 the estimate failed or is degenerate (one line with the status and the reason; ``result.json``
is still written; :func:`stereo_ro.statuses.exit_code_for_status`); 4 cut short by the environment
(a worker killed, out of memory, a full disk: finished pairs are kept); 1 a bug of stereo_ro (one
line, the traceback with ``-v``); 130 Ctrl-C, 143 SIGTERM.
"""

from __future__ import annotations

import errno
import functools
import logging
import sys
import traceback
import warnings

import click

from ..errors import ExitCode, InputError, RunCutShort, Terminated
from ..statuses import exit_code_for_status

# errno values that mean the environment ran out (the input is fine): exit 4, not 2.
EXHAUSTED_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.ENOMEM, errno.EFBIG}


def one_line(text, limit=None):
    """``text`` on one line (whitespace runs collapsed), cut to ``limit`` characters."""
    text = " ".join(str(text).split())
    return text if limit is None or len(text) <= limit else text[: limit - 3] + "..."


intrinsics_option = click.option(
    "--intrinsics", "intrinsics", required=True, multiple=True, type=click.Path(),
    help="Calibration file, recognised from its content: OpenCV (stereo_calib's intrinsics.yml, calibration "
         "output; YAML, XML, JSON), ROS camera_info, Kalibr/OpenVINS, EuRoC sensor.yaml, camodocal/VINS, "
         "ORB-SLAM2/3, mrcal, COLMAP cameras.txt/.bin, Basalt, stereo_ro JSON. Once for a file with both "
         "cameras (a single-camera file is then used for both views, with a warning), or twice: LEFT, then RIGHT.")


def intrinsics_files(intrinsics, *, at_most=2):
    """The ``--intrinsics`` values as a list of one or two paths (UsageError beyond ``at_most``)."""
    files = list(intrinsics)
    if len(files) > at_most:
        raise click.UsageError(f"--intrinsics given {len(files)} times; at most {at_most}"
                               + (" (LEFT, then RIGHT)" if at_most == 2 else " (one camera)"))
    return files


class ImageSize(click.ParamType):
    """``WxH`` (``752x480``), as ``(width, height)``."""

    name = "WxH"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        import re

        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(value))
        if m is None or int(m.group(1)) <= 0 or int(m.group(2)) <= 0:
            self.fail(f"expected WIDTHxHEIGHT in pixels, e.g. 752x480; got {value!r}", param, ctx)
        return int(m.group(1)), int(m.group(2))


image_size_option = click.option(
    "--image-size", "image_size", type=ImageSize(), multiple=True,
    help="Image size WxH for calibration files that have none (OpenCV stereo_calib's intrinsics.yml): once for "
         "both cameras, or twice (left, then right). Checked against a file that has one.")


def image_sizes(values):
    """``--image-size`` values as None, one size, or (left, right)."""
    values = list(values)
    if len(values) > 2:
        raise click.UsageError(f"--image-size given {len(values)} times; at most 2 (left, then right)")
    return None if not values else (values[0] if len(values) == 1 else values)
out_option = click.option("--out", "out_dir", type=click.Path(), default=None,
                          help="Output folder (default: <input name>_ro beside the input).")
FROM_CALIBRATION = "from-calibration"


class Length(click.ParamType):
    """A length with its unit, ``120mm``, ``12 cm``, ``0.12m`` or ``4.7in``, converted to millimetres."""

    name = "LENGTH"
    UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}

    def convert(self, value, param, ctx):
        if isinstance(value, float) or value == FROM_CALIBRATION:
            return value
        import math
        import re

        m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*([a-zA-Z]+)\s*", str(value))
        unit = m.group(2).lower() if m else None
        if m is None or unit not in self.UNITS_MM:
            self.fail(f"expected a length with a unit ({', '.join(self.UNITS_MM)}), e.g. 120mm; got {value!r}",
                      param, ctx)
        try:
            number = float(m.group(1))
        except ValueError:
            self.fail(f"expected a length with a unit, e.g. 120mm; got {value!r}", param, ctx)
        if not math.isfinite(number) or number <= 0:
            self.fail(f"expected a positive length, got {value!r}", param, ctx)
        return number * self.UNITS_MM[unit]


def baseline_option(f):
    """``--baseline 120mm`` (any unit) or ``--baseline-mm 120``, combined into ``baseline_mm``."""
    f = click.option("--baseline-mm", "baseline_number_mm", type=click.FloatRange(min=0.0, min_open=True),
                     default=None, help="The same in millimetres, as a bare number.")(f)
    f = click.option("--baseline", "baseline_length_mm", type=Length(), default=None,
                     help="Metric baseline length with its unit (120mm, 12cm, 0.12m), or from-calibration: "
                          "|T| of the calibration's metric pose (ROS P2, Kalibr T_cn_cnm1, ORB-SLAM Camera.bf, "
                          "an OpenCV T with T_units...); extrinsics.yml then has T in mm (else |T| = 1).")(f)

    @functools.wraps(f)
    def wrapper(*args, baseline_length_mm=None, baseline_number_mm=None, **kwargs):
        if baseline_length_mm is not None and baseline_number_mm is not None:
            raise click.UsageError("give --baseline or --baseline-mm, not both")
        value = baseline_length_mm if baseline_length_mm is not None else baseline_number_mm
        return f(*args, baseline_mm=value, **kwargs)

    return wrapper
overwrite_option = click.option("--overwrite", is_flag=True, help="Replace the results of an earlier run.")
write_unusable_option = click.option(
    "--write-unusable", is_flag=True,
    help="Write extrinsics.yml for a degenerate or failed estimate too (exit 3 still); by default only "
         "result.json and the report say what was found, so that no OpenCV reader uses such a pose.")
SEED = click.IntRange(0, 2**32 - 1)  # NumPy seeds are non-negative 32-bit words
seed_option = click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the robust search.")


def verbosity_options(f):
    """``-v/--verbose`` and ``-q/--quiet`` (counted), combined into ``verbosity``."""
    f = click.option("-q", "--quiet", count=True, help="Print less (only errors).")(f)
    f = click.option("-v", "--verbose", count=True, help="Print more (-v: tracebacks and debug logging).")(f)

    @functools.wraps(f)
    def wrapper(*args, verbose=0, quiet=0, **kwargs):
        verbosity = verbose - quiet
        logging.basicConfig(level=max(10, 30 - 10 * verbosity))
        return f(*args, verbosity=verbosity, **kwargs)

    return wrapper


jobs_option = click.option("--jobs", "-j", type=click.IntRange(1, None), default=1, show_default=True,
                           help="Worker processes for the pairs (results are identical to --jobs 1).")
resume_option = click.option(
    "--resume", is_flag=True,
    help="Keep the pairs an earlier (interrupted) run finished from the same inputs and options (their "
         "fingerprint; a mismatch is refused, saying what differs); solve the rest. With --overwrite: solve "
         "the mismatched pairs again instead.")


RESUMABLE = "finished pairs are kept (--resume completes the run)"


def guarded(call, verbosity, interrupted="nothing was written"):
    """``call()`` with every failure turned into one stderr line and its :class:`ExitCode`.

    InputError and unreadable files exit 2; RunCutShort, MemoryError and a full disk exit 4;
    Ctrl-C 130 and SIGTERM 143 (the line ends with ``interrupted``: what is left, e.g.
    :data:`RESUMABLE`); anything else is a bug of stereo_ro, exit 1. ``-v`` adds the traceback.
    """
    def fail(code, text, with_traceback=True):
        if verbosity > 0 and with_traceback:
            click.echo(traceback.format_exc(), err=True, nl=False)
        click.echo(f"stereo-ro: {text}", err=True)
        raise SystemExit(int(code)) from None

    try:
        with warnings.catch_warnings():
            if verbosity <= 0:
                # NumPy's and the solvers' RuntimeWarnings (overflow, a singular step) are for
                # -v: the status and the one error line say what went wrong. The pool's
                # workers take this filter over (stereo_ro.batch).
                warnings.simplefilter("ignore", RuntimeWarning)
            return call()
    except KeyboardInterrupt as exc:
        term = isinstance(exc, Terminated)
        what = "terminated (SIGTERM)" if term else "interrupted"
        fail(ExitCode.SIGTERM if term else ExitCode.SIGINT, f"{what}; {interrupted}", with_traceback=False)
    except RunCutShort as exc:
        fail(ExitCode.CUT_SHORT, f"error: {one_line(exc)}")
    except MemoryError:
        kept = "; finished pairs are kept (--resume completes the run)" if interrupted == RESUMABLE else ""
        fail(ExitCode.CUT_SHORT, f"error: out of memory{kept}")
    except InputError as exc:
        fail(ExitCode.BAD_INPUT, f"error: {one_line(exc)}")
    except OSError as exc:
        text = f"{exc.filename}: {exc.strerror}" if exc.filename else (exc.strerror or str(exc))
        code = ExitCode.CUT_SHORT if exc.errno in EXHAUSTED_ERRNOS else ExitCode.BAD_INPUT
        fail(code, f"error: {one_line(text, 300)}")
    except Exception as exc:  # noqa: BLE001  (a bug: one line, the traceback with -v)
        text = one_line(f"{type(exc).__name__}: {exc}", 300)
        fail(ExitCode.BUG, f"internal error: {text} (run with -v for the traceback; please report it)")


def run_pipeline(call, verbosity, describe=None, interrupted="nothing was written"):
    """Run ``call()`` through :func:`guarded`; a result whose status is not usable exits 3.

    ``describe(result)`` gives the lines printed on success (default :func:`summary`).
    """
    result = guarded(call, verbosity, interrupted)
    code = exit_code_for_status(result["status"])
    if verbosity >= 0 and code == ExitCode.OK:
        click.echo((describe or summary)(result))
        shown = set((result.get("calibration") or {}).get("warnings", []))  # on stdout (calibration_lines)
        for line in result.get("warnings", []):  # a failure says its reason in one line, below
            if line not in shown:
                click.echo(f"stereo-ro: warning: {line}", err=True)
    if code != ExitCode.OK:
        if verbosity >= 0:  # what the calibration assumed is said whatever the estimate gave
            for line in calibration_lines(result):
                click.echo(line)
        click.echo(f"stereo-ro: {result['status']}: {one_line(result['message'], 500)} "
                   f"(see {result['out_dir']}/result.json)", err=True)
        raise SystemExit(int(code))
    return result


class ProgressBar:
    """A progress bar on stderr for multi-pair work, made at the first pair (none with -q).

    Called as ``progress(outcome, done, total)`` by :func:`stereo_ro.batch.run_pairs`; use it
    as a context manager so the bar's line is ended on every exit.
    """

    def __init__(self, verbosity, label):
        self.verbosity, self.label, self.bar = verbosity, label, None

    def __call__(self, outcome, done, total):
        if self.verbosity < 0 or total <= 1:
            return
        stream = sys.stderr
        if not stream.isatty():  # a log, not a terminal: one line per pair with -v
            if self.verbosity > 0:
                click.echo(f"{self.label} {done}/{total}: {outcome.name}: {outcome.status}", err=True)
            return
        if self.bar is None:
            self.bar = click.progressbar(length=total, label=self.label, file=stream,
                                         show_pos=True, item_show_func=lambda o: None if o is None else
                                         f"{o.name}: {o.status}")
            self.bar.__enter__()
        self.bar.update(1, outcome)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


def pose_lines(result):
    """The status, rotation angle and t lines shared by every command's summary."""
    import numpy as np

    from ..geometry import rotation_angle

    R = np.asarray(result["R"], float)
    return [f"status: {result['status']} ({result['message']})",
            f"rotation: {np.rad2deg(rotation_angle(R, np.eye(3))):.4f} deg +- {result['rotation_sigma_deg']:.3g}",
            f"t: {np.round(result['t'], 6).tolist()} (baseline +- {result['baseline_sigma_deg']:.3g} deg)"]


def opencv_line(cv, what=""):
    """One line: OpenCV's pose against stereo_ro's, or why there is none."""
    cv = cv or {}
    if cv.get("ok") and cv.get("rotation_angle_deg") is not None:
        return (f"opencv ({cv.get('method')}{what}): rotation {cv['rotation_angle_deg']:.3g} deg, "
                f"baseline {cv['baseline_angle_deg']:.3g} deg from stereo_ro")
    return f"opencv: {cv.get('error')}"


def calibration_lines(result):
    """The calibration's warnings (one camera for both views...) and where the baseline came from."""
    lines = [f"warning: {w}" for w in (result.get("calibration") or {}).get("warnings", [])]
    if result.get("baseline_mm") is not None and result.get("baseline_source"):
        lines.append(f"baseline: {result['baseline_mm']:.6g} mm ({result['baseline_source']})")
    return lines


def summary(result):
    """A few lines for the terminal."""
    lines = calibration_lines(result) + pose_lines(result)
    lines.append(f"inliers: {result['inliers']} of {result['matches']}, rms {result['rms_px']:.3g} px, "
                 f"sigma {result['sigma_px']:.3g} px")
    lines.append(opencv_line(result.get("opencv")))
    lines.append(f"written: {', '.join(result['files'])} in {result['out_dir']}")
    return "\n".join(lines)
