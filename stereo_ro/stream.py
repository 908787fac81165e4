"""Long sequences as a stream: pairs made as they are needed, rows written as they finish, flat memory.

:func:`solve_sequence_stream` is :func:`stereo_ro.calibrate.solve_sequence` for sequences of
more frame pairs than :attr:`SequenceOptions.embed_max`: the pairs are generated one by one
from the sorted frame list, at most :attr:`SequenceOptions.window` are out on the executor at
once, each finished pair's row goes to ``sequence.csv`` and ``sequence.json`` (in frame order,
through a reorder buffer no larger than the window) in the run's temporary folder, and the
parent keeps four numbers a pair for the summary. ``result.json`` then carries the summary
(counts by status, the worst pairs, the series' ranges) instead of every row, and
``report.html`` plots the rotation angle and the inliers over the sequence and lists the
worst pairs. The files are committed together at the end, as every run's.
"""

from __future__ import annotations

import csv
import heapq
import html
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["SequenceOptions", "solve_sequence_stream", "iter_sequence_pairs"]


@dataclass(frozen=True)
class SequenceOptions:
    """How :func:`stereo_ro.calibrate.solve_sequence` treats long sequences.

    Attributes
    ----------
    embed_max : int
        Up to this many frame pairs, ``result.json`` embeds every row and the report shows
        every pair (today's behaviour); beyond it the run streams (this module).
    window : int
        Pairs out on the executor at once while streaming.
    worst : int
        Pairs listed in the streamed report and summary.
    """

    embed_max: int = 2000
    window: int = 512
    worst: int = 20


def iter_sequence_pairs(frames, step):
    """The ImagePairs of :func:`stereo_ro.pairing.sequence_frames`, made one at a time."""
    from .pairing import ImagePair, _safe_name

    seen = {}
    for a, b in zip(frames, frames[step:]):
        n = _safe_name(f"{a.stem}_{b.stem}")
        k = seen.get(n, 0)
        seen[n] = k + 1
        yield ImagePair(n if k == 0 else f"{n}-{k + 1}", a, b)


def _frames(folder, step):
    from .pairing import sequence_frame_files

    return sequence_frame_files(folder, step)


def count_pairs(folder, step):
    return len(_frames(folder, step)) - step


def _svg_series(values, label, width=900, height=160):
    """A small SVG line of a series (NaN gaps), at most ``width`` points (the range per bucket)."""
    v = np.asarray(values, float)
    n = len(v)
    ok = np.isfinite(v)
    if not ok.any():
        return f"<p>{html.escape(label)}: no values</p>"
    lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
    span = hi - lo or 1.0
    buckets = np.array_split(np.arange(n), min(n, width))
    pts = []
    for i, b in enumerate(buckets):
        seg = v[b][np.isfinite(v[b])]
        if seg.size:
            x = i * width / max(len(buckets) - 1, 1)
            for y in (seg.min(), seg.max()):
                pts.append(f"{x:.1f},{height - 10 - (y - lo) / span * (height - 20):.1f}")
    return (f"<h3>{html.escape(label)} (min {lo:.4g}, max {hi:.4g}, {n} pairs)</h3>"
            f"<svg width='{width}' height='{height}' style='border:1px solid #ccc'>"
            f"<polyline fill='none' stroke='#1f77b4' stroke-width='1' points='{' '.join(pts)}'/></svg>")


def solve_sequence_stream(folder, calibration, out_dir, *, step=1, features=None, robust=None, seed=0, executor,
                          resume=False, overwrite=False, progress=None, options=None):
    """:func:`stereo_ro.calibrate.solve_sequence` as a stream (module notes); the same arguments.

    Returns
    -------
    dict
        The contents of ``result.json``: ``status``, ``summary`` (not ``rows``), plus ``out_dir``.
    """
    from .calibrate import SEQUENCE_FILES, _check_out, check_resume_top, remove_if_empty, run_fingerprint
    from .inputs import image_size, load_cameras
    from .pipeline import plain
    from .runstate import OutputLock

    opts = options or SequenceOptions()
    t0 = time.perf_counter()
    frames = _frames(folder, step)
    total = len(frames) - step
    # One moving camera: the left camera of a two-camera file; the size from the frames (as embedded).
    first = next(iter_sequence_pairs(frames, step))
    cams = load_cameras(calibration, (image_size(first.left), None), two_views=False)
    cam, source = cams.left, cams.source
    out = _check_out(out_dir, overwrite, resume, SEQUENCE_FILES)
    with OutputLock(out) as lock:  # a second run on this folder refuses at once
        out = _check_out(out, overwrite, resume, SEQUENCE_FILES)  # under the lock
        fp = run_fingerprint("sequence", iter_sequence_pairs(frames, step), (cam, cam),
                             {"features": features or {}, "robust": robust or {}, "seed": seed, "step": step})
        check_resume_top(out, "stereo_ro.sequence_result", fp, resume, overwrite)
        created = not out.exists()
        out.mkdir(exist_ok=True)
        try:
            rec = _run_stream(folder, frames, total, step, cam, source, out, fp, features, robust, seed, executor,
                              resume, overwrite, progress, opts, t0, lock)
        except BaseException:
            remove_if_empty(out, created)
            raise
    result = plain(rec)
    result["out_dir"] = str(out)
    return result


def _resumable(root, pairs, prints, overwrite):
    """Before a resumed stream: which pairs are finished with this run's fingerprint (a bool a pair).

    Refuses (InputError, :func:`stereo_ro.batch.check_resumable`) finished pairs of other inputs or
    options (unless ``overwrite``: they are solved again) and, without ``overwrite``, pair folders
    that are not this run's. Only the pairs with a ``result.json`` have their images read here.
    """
    from .batch import _read_existing, check_resumable, foreign_pairs
    from .runstate import differences

    done, mismatched, names = [], [], set()
    for p in pairs:
        names.add(p.name)
        existing = _read_existing(root / p.name)
        diff = None if existing is None else differences(existing.get("fingerprint"), prints(p))
        if diff and not overwrite:
            mismatched.append((p.name, diff))
        done.append(existing is not None and not diff)
    check_resumable(root, mismatched, foreign_pairs(root, names) if not overwrite else ())
    return np.array(done, dtype=bool)


def _run_stream(folder, frames, total, step, cam, source, out, fp, features, robust, seed, executor, resume,
                overwrite, progress, opts, t0, lock):
    """The locked part of :func:`solve_sequence_stream`: the pairs, the tables, the commit; the record."""
    from .batch import PAIRS_FOLDER, PairOutcome, _read_existing, _solve_one, pair_fingerprint
    from .calibrate import (
        SEQUENCE_COLUMNS,
        SEQUENCE_FILES,
        _csv_value,
        _drop_stale_pairs,
        _sequence_row,
        _start_over,
        _write_json,
    )
    from .pipeline import (
        USABLE_STATUSES,
        commit_folder,
        make_temporary_folder,
        plain,
        remove_temporaries,
        remove_temporaries_within,
        versions,
    )

    def prints(p):
        return pair_fingerprint(p, (cam, cam), features, robust, None, seed, "sequence")

    _start_over(out, overwrite, resume)
    root = out / PAIRS_FOLDER
    root.mkdir(exist_ok=True)
    remove_temporaries_within(root)  # a killed run's, at once (the pairs skip their own clean-up)
    finished = _resumable(root, iter_sequence_pairs(frames, step), prints, overwrite) if resume else None
    remove_temporaries(out)
    tmp = make_temporary_folder(out)
    rot = np.full(total, np.nan, dtype=np.float32)
    inl = np.full(total, -1, dtype=np.int32)
    counts = {}
    worst = []  # heap of (badness, index, row): the pairs the report lists
    done = [0]
    pending = {}  # index -> row, finished ahead of the next row in frame order
    next_row = [0]
    names = {}
    csv_file = open(tmp / "sequence.csv", "w", encoding="utf-8", newline="")
    json_file = open(tmp / "sequence.json", "w", encoding="utf-8")
    try:
        writer = csv.DictWriter(csv_file, fieldnames=SEQUENCE_COLUMNS, lineterminator="\n")
        writer.writeheader()
        convention = "X_b = R @ X_a + t for frame a -> frame b (a before b), |t| = 1; q = (w, x, y, z)"
        json_file.write('{"convention": ' + json.dumps(convention) + ', "columns": ' +
                        json.dumps(list(SEQUENCE_COLUMNS)) + ', "rows": [')

        def flush():
            while next_row[0] in pending:
                row = pending.pop(next_row[0])
                writer.writerow({k: _csv_value(v) for k, v in row.items()})
                json_file.write(("," if next_row[0] else "") + "\n  " + json.dumps(plain(row), allow_nan=False))
                next_row[0] += 1

        def record(index, outcome):
            row = _sequence_row(outcome)
            rot[index] = np.nan if row["rotation_deg"] is None else row["rotation_deg"]
            inl[index] = -1 if row["inliers"] is None else row["inliers"]
            counts[row["status"]] = counts.get(row["status"], 0) + 1
            bad = (0.0 if row["status"] in USABLE_STATUSES else 1e9) + (row["rms_px"] or 0.0)
            item = (bad, -index, {k: row[k] for k in ("pair", "frame_a", "frame_b", "status", "rms_px", "inliers",
                                                      "message")})
            if len(worst) < opts.worst:
                heapq.heappush(worst, item)
            elif item > worst[0]:
                heapq.heapreplace(worst, item)
            pending[index] = row
            flush()
            done[0] += 1
            if progress is not None:
                progress(outcome, done[0], total)

        def tasks():
            for index, p in enumerate(iter_sequence_pairs(frames, step)):
                names[p.name] = (index, p)
                folder_p = root / p.name
                existing = _read_existing(folder_p) if finished is not None and finished[index] else None
                if existing is not None:
                    record(index, PairOutcome(p.name, folder_p, existing, resumed=True, left=str(p.left),
                                              right=str(p.right)))
                    names.pop(p.name)
                    continue
                yield (p.name, str(p.left), str(p.right), (cam, cam), str(folder_p), features, robust, None, seed,
                       overwrite or resume, prints(p))

        def finish(result):
            name, rec, error = result
            index, p = names.pop(name)
            record(index, PairOutcome(name, root / name, rec, error, left=str(p.left), right=str(p.right)))

        executor.stream_tasks(_solve_one, tasks(), finish, opts.window, total=total)
        if pending or next_row[0] != total:
            raise RuntimeError(f"stream: {next_row[0]} of {total} rows written")  # a bug, never input
        json_file.write("\n]}\n")
        csv_file.close()
        json_file.close()
        usable = sum(v for k, v in counts.items() if k in USABLE_STATUSES)
        if usable == 0 and counts.get("input_error", 0) == total:
            first = next(iter(sorted(worst, reverse=True)), None)
            raise InputError(first[2]["message"] if first else f"{folder}: every pair failed")
        bad = total - usable
        worst_rows = [w[2] for w in sorted(worst, reverse=True)]
        summary = {"pairs": total, "by_status": counts,
                   "rotation_deg": {"min": _f(np.nanmin(rot)), "median": _f(np.nanmedian(rot)),
                                    "max": _f(np.nanmax(rot))} if np.isfinite(rot).any() else None,
                   "inliers": {"min": int(inl[inl >= 0].min()), "median": float(np.median(inl[inl >= 0])),
                               "max": int(inl.max())} if (inl >= 0).any() else None,
                   "worst": worst_rows}
        rec = {"format": "stereo_ro.sequence_result", "version": 1, "convention": convention,
               "folder": str(folder), "step": step, "intrinsics": source, "streamed": True,
               "status": "ok" if not bad else "degenerate_pairs", "ok": not bad,
               "message": (f"{total} frame pairs, all usable" if not bad else
                           f"{bad} of {total} frame pairs degenerate or failed (see sequence.csv)"),
               "summary": summary, "warnings": [f"pair {w['pair']}: {w['status']}: {w['message']}"
                                                for w in worst_rows if w["status"] not in USABLE_STATUSES],
               "versions": versions(), "fingerprint": fp, "executor": executor.describe()}
        page = ("<!doctype html><html><head><meta charset='utf-8'><title>stereo_ro sequence</title></head><body>"
                f"<h1>stereo_ro sequence: {html.escape(str(folder))} (step {step})</h1>"
                f"<p>{html.escape(rec['message'])}; by status: {html.escape(json.dumps(counts))}</p>"
                + _svg_series(rot, "rotation angle between frames, deg") + _svg_series(
                    np.where(inl >= 0, inl, np.nan), "inliers")
                + "<h2>worst pairs</h2><table border='1' cellpadding='3'><tr><th>pair</th><th>status</th>"
                  "<th>rms px</th><th>inliers</th><th>message</th></tr>"
                + "".join(f"<tr><td>{html.escape(w['pair'])}</td><td>{html.escape(w['status'])}</td>"
                          f"<td>{'' if w['rms_px'] is None else format(w['rms_px'], '.3g')}</td>"
                          f"<td>{'' if w['inliers'] is None else w['inliers']}</td>"
                          f"<td>{html.escape(str(w['message'] or ''))}</td></tr>" for w in worst_rows)
                + "</table></body></html>\n")
        (tmp / "report.html").write_text(page, encoding="utf-8")
        rec["files"] = ["sequence.csv", "sequence.json", "report.html", "result.json"]
        rec["timings"] = {"total_s": time.perf_counter() - t0}
        _write_json(tmp / "result.json", rec)
        if overwrite:
            _drop_stale_pairs(out, iter_sequence_pairs(frames, step))
        lock.check()  # still this run's folder
        commit_folder(tmp, out, names=SEQUENCE_FILES)
    except OSError as exc:
        raise InputError(f"{out}: cannot write the results ({exc.strerror or exc})") from None
    finally:
        csv_file.close()
        json_file.close()
        if tmp.exists():
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
    return rec



def _f(x):
    return float(x)
