"""Options shared by the ``stereo-ro`` commands, and the one place that turns errors into exit codes.

Exit codes: 0 success; 2 bad input (one line ``stereo-ro: error: <file>: <problem>`` on
stderr, the traceback only with ``-v``); 3 the estimate failed or is degenerate (one line with
the status and the reason; ``result.json`` is still written); 1 a bug of stereo_ro (one line,
the traceback with ``-v``); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import functools
import logging
import sys
import traceback
import warnings

import click

from ..errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_DEGENERATE = 0, 1, 2, 3

intrinsics_option = click.option(
    "--intrinsics", "intrinsics", required=True, type=click.Path(),
    help="Calibration of the two cameras: OpenCV intrinsics.yml (M1 D1 M2 D2), ROS camera_info, Kalibr or "
         "stereo_ro JSON (one camera is used for both views).")
out_option = click.option("--out", "out_dir", type=click.Path(), default=None,
                          help="Output folder (default: <input name>_ro beside the input).")
class Length(click.ParamType):
    """A length with its unit, ``120mm``, ``12 cm``, ``0.12m`` or ``4.7in``, converted to millimetres."""

    name = "LENGTH"
    UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}

    def convert(self, value, param, ctx):
        if isinstance(value, float):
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
                     help="Metric baseline length with its unit (120mm, 12cm, 0.12m); extrinsics.yml then has "
                          "T in mm (else |T| = 1).")(f)

    @functools.wraps(f)
    def wrapper(*args, baseline_length_mm=None, baseline_number_mm=None, **kwargs):
        if baseline_length_mm is not None and baseline_number_mm is not None:
            raise click.UsageError("give --baseline or --baseline-mm, not both")
        value = baseline_length_mm if baseline_length_mm is not None else baseline_number_mm
        return f(*args, baseline_mm=value, **kwargs)

    return wrapper
overwrite_option = click.option("--overwrite", is_flag=True, help="Replace the results of an earlier run.")
seed_option = click.option("--seed", type=int, default=0, show_default=True, help="Seed of the robust search.")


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
resume_option = click.option("--resume", is_flag=True,
                             help="Keep the pairs an earlier (interrupted) run finished; solve the rest.")


def run_pipeline(call, verbosity, describe=None):
    """Run ``call()``; InputError/OSError exit 2 with one line, a degenerate status exits 3.

    ``describe(result)`` gives the lines printed on success (default :func:`summary`).
    """
    try:
        with warnings.catch_warnings():
            if verbosity <= 0:
                # NumPy's and the solvers' RuntimeWarnings (overflow, a singular step) are for
                # -v: the status and the one error line say what went wrong. The pool's
                # workers take this filter over (stereo_ro.batch).
                warnings.simplefilter("ignore", RuntimeWarning)
            result = call()
    except (InputError, OSError) as exc:
        if verbosity > 0:
            click.echo(traceback.format_exc(), err=True, nl=False)
        if isinstance(exc, InputError):
            text = " ".join(str(exc).split())
        else:
            text = f"{exc.filename}: {exc.strerror}" if exc.filename else (exc.strerror or str(exc))
        click.echo(f"stereo-ro: error: {text}", err=True)
        raise SystemExit(EXIT_INPUT) from None
    except KeyboardInterrupt:
        click.echo("stereo-ro: interrupted; finished pairs are kept (--resume completes the run)", err=True)
        raise SystemExit(130) from None
    except Exception as exc:  # noqa: BLE001  (a bug: one line, the traceback with -v)
        if verbosity > 0:
            click.echo(traceback.format_exc(), err=True, nl=False)
        text = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        click.echo(f"stereo-ro: internal error: {text} (run with -v for the traceback; please report it)", err=True)
        raise SystemExit(EXIT_INTERNAL) from None
    from ..robust import status_exit_code  # the one table of statuses and their exit codes

    usable = status_exit_code(result["status"]) == 0
    if verbosity >= 0 and usable:
        click.echo((describe or summary)(result))
        for line in result.get("warnings", []):  # a failure says its reason in one line, below
            click.echo(f"stereo-ro: warning: {line}", err=True)
    if not usable:
        click.echo(f"stereo-ro: {result['status']}: {result['message']} (see {result['out_dir']}/result.json)",
                   err=True)
        raise SystemExit(EXIT_DEGENERATE)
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


def summary(result):
    """A few lines for the terminal."""
    lines = pose_lines(result)
    lines.append(f"inliers: {result['inliers']} of {result['matches']}, rms {result['rms_px']:.3g} px, "
                 f"sigma {result['sigma_px']:.3g} px")
    lines.append(opencv_line(result.get("opencv")))
    lines.append(f"written: {', '.join(result['files'])} in {result['out_dir']}")
    return "\n".join(lines)
