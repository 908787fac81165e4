"""Benchmark of ``stereo_ro.minimal.five_pair_solutions`` against OpenCV's five-point solver.

Everything is synthetic and seeded; the markdown tables go to stdout, progress to stderr.

Sections
--------
agreement
    On seeded five-pair problems of several scene kinds (noise-free, so the true pose is one of
    the solutions), the essential matrices of each method (iterate, continuation, eigen) against
    ``cv2.findEssentialMat`` on exactly five points (which returns every solution of its
    kernel, stacked 3k x 3). Two sets agree when they match one to one, up to scale and sign,
    to ``AGREE_TOL`` in Frobenius norm. Every difference is classified:

    * ``opencv_inaccurate``: OpenCV's matrix is farther than ``AGREE_TOL`` from ours but Newton's
      method on Horn's equations, started from it, lands on ours (the same root, computed less
      accurately: OpenCV does not polish);
    * ``opencv_missing``: a solution of ours (residual <= 1e-10) that OpenCV does not return;
    * ``stereo_ro_missing``: an OpenCV matrix that polishes to a valid root the method did not return;
    * ``opencv_spurious``: an OpenCV matrix that is not near any root (polishing fails) or repeats one.

    It also reports the distribution of the number of real solutions, whether the true pose is
    among them, the continuation's path statistics (jumps detected, retracks) and, per method, the
    rate of missed and spurious solutions against the union of every verified root.
ablation
    The options of each method (§2C's start strategies, §2D's start d, the batch size and stopping
    rule; the continuation's symmetry, reverse tracking and retracking): missed roots and time.
timing
    Time per problem of each method, one problem per call and all problems in one call, and of
    ``cv2.findEssentialMat`` on five points, in the same run, single-threaded.

Usage
-----
    python scripts/bench_minimal.py                    # 1000 problems per kind, all sections
    python scripts/bench_minimal.py --quick            # a smoke run (a few seconds)
    python scripts/bench_minimal.py --problems 200 --kinds general --sections agreement
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from stereo_ro import minimal  # noqa: E402
from stereo_ro.geometry import essential_matrix  # noqa: E402
from stereo_ro.scene import make_scene  # noqa: E402

cv2.setNumThreads(1)

METHODS = ("iterate", "continuation", "eigen")
KINDS = ("general", "near_planar", "narrow_field", "random_rays")
AGREE_TOL = 1e-6  # two unit essential matrices are equal (Frobenius, after sign alignment)
SWEEP = (1e-9, 1e-6, 1e-4, 1e-2)  # agreement is also reported at these tolerances
SAME_ROOT_TOL = 1e-8  # after polishing, the same root
SEED = 20240611


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# Problems


def random_rays(rng, half_angle_deg=50.0):
    """Five pairs of random unit rays within a cone about +z (no underlying scene: any number of
    real solutions, including none)."""
    out = []
    for _ in range(2):
        v = rng.standard_normal((5, 3))
        v[:, 2] = np.abs(v[:, 2]) / np.tan(np.deg2rad(half_angle_deg)) + 0.1
        out.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    return out


def make_problems(kind, count, seed):
    """Rays (count, 5, 3) each side, true essential matrices (or None) of one scene kind.

    Scene kinds come from :func:`stereo_ro.scene.make_scene` (noise-free, 5 points); every ray
    has ``z > 0``, so OpenCV can take normalised image coordinates ``x / z``.
    """
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    L, R, E = [], [], []
    for _ in range(count):
        if kind == "random_rays":
            l, r = random_rays(rng)
            e = None
        else:
            s = make_scene(kind, n=5, sigma_px=0.0, rng=rng)
            l, r = s.rays_left, s.rays_right
            e = minimal.essential_canonical(essential_matrix(s.R_right_from_left, s.t_right_from_left))
        L.append(l)
        R.append(r)
        E.append(e)
    return np.array(L), np.array(R), E


def opencv_essentials(l, r):
    """``cv2.findEssentialMat`` on exactly five points: every solution of its kernel (k, 3, 3)."""
    xl = np.ascontiguousarray(l[:, :2] / l[:, 2:])
    xr = np.ascontiguousarray(r[:, :2] / r[:, 2:])
    E, _ = cv2.findEssentialMat(xl, xr, focal=1.0, pp=(0.0, 0.0), method=cv2.RANSAC, prob=0.999,
                                threshold=1e-3)
    if E is None or E.size == 0:
        return np.zeros((0, 3, 3))
    return minimal.essential_canonical(E.reshape(-1, 3, 3))


# ---------------------------------------------------------------------------
# Comparing sets of essential matrices


def _match(A, B, tol):
    """Greedy one-to-one matching of two sets of canonical essential matrices within ``tol``."""
    if len(A) == 0 or len(B) == 0:
        return [], list(range(len(A))), list(range(len(B)))
    D = np.linalg.norm(A[:, None] - B[None], axis=(2, 3))
    pairs = []
    used_a, used_b = set(), set()
    for flat in np.argsort(D, axis=None):
        i, j = divmod(int(flat), D.shape[1])
        if D[i, j] >= tol:
            break
        if i in used_a or j in used_b:
            continue
        pairs.append((i, j))
        used_a.add(i)
        used_b.add(j)
    return pairs, [i for i in range(len(A)) if i not in used_a], [j for j in range(len(B)) if j not in used_b]


def polish_essentials(F, E):
    """Newton's method on Horn's equations from each essential matrix; the roots reached (canonical E)."""
    if len(E) == 0:
        return np.zeros((0, 3, 3)), np.zeros(0, bool)
    q, d = minimal._horn_from_essential(E)
    q, d, res, _, conv = minimal.polish(np.broadcast_to(F, (len(E), 6, 4, 4)), q, d, iterations=8)
    ok = conv & (res < minimal.RESIDUAL_TOL)
    return minimal._essential_of(q, d), ok


def classify(ours, theirs, F):
    """Differences between a method's set and OpenCV's set for one problem.

    Returns
    -------
    strict : bool
        The sets match one to one within ``AGREE_TOL``.
    reasons : Counter
    """
    pairs, only_ours, only_cv = _match(ours, theirs, AGREE_TOL)
    reasons = collections.Counter()
    if not only_ours and not only_cv:
        return True, reasons
    Ep, ok = polish_essentials(F, theirs[only_cv])
    left_ours = set(only_ours)
    seen = []
    for k, j in enumerate(only_cv):
        if not ok[k]:
            reasons["opencv_spurious"] += 1
            continue
        # the root OpenCV's matrix polishes to
        if any(np.linalg.norm(Ep[k] - e) < SAME_ROOT_TOL for e in seen):
            reasons["opencv_spurious"] += 1  # a repeat of a root OpenCV already returned
            continue
        seen.append(Ep[k])
        hit = [i for i in left_ours if np.linalg.norm(ours[i] - Ep[k]) < SAME_ROOT_TOL]
        if hit:
            reasons["opencv_inaccurate"] += 1
            left_ours.discard(hit[0])
        elif any(np.linalg.norm(ours[i] - Ep[k]) < SAME_ROOT_TOL for i, _ in pairs):
            reasons["opencv_spurious"] += 1  # a second, inaccurate copy of a root matched already
        else:
            reasons["stereo_ro_missing"] += 1
    reasons["opencv_missing"] += len(left_ours)
    return False, reasons


def verified_union(F, cv_sets, batches):
    """Per problem, every verified root: the solutions of the given batches (residual <= 1e-10 by
    construction) and OpenCV's matrices that Newton's method polishes onto a root."""
    batches = list(batches)
    union = []
    for p in range(len(F)):
        pe, ok = polish_essentials(F[p], cv_sets[p])
        roots = np.concatenate([B.E[B.problem_E == p] for B in batches] + [pe[ok]])
        uniq = []
        for e in roots:
            if not any(np.linalg.norm(e - u) < SAME_ROOT_TOL for u in uniq):
                uniq.append(e)
        union.append(np.array(uniq).reshape(-1, 3, 3))
    return union


def missed_count(union, B):
    """Roots of the union that batch ``B`` did not return, and problems with any missing."""
    missed = problems = 0
    for p in range(len(union)):
        _, mo, _ = _match(union[p], B.E[B.problem_E == p], SAME_ROOT_TOL)
        missed += len(mo)
        problems += bool(mo)
    return missed, problems


# ---------------------------------------------------------------------------
# Sections


def agreement(kinds, count, seed, out):
    summary = []
    for kind in kinds:
        L, R, E_true = make_problems(kind, count, seed)
        l, r, _ = minimal._check_input(L, R)
        F = minimal.bilinear_system(l, r)
        log(f"[agreement] {kind}: {count} problems")
        cv_sets = [opencv_essentials(L[p], R[p]) for p in range(count)]
        results = {}
        for m in METHODS:
            t0 = time.perf_counter()
            results[m] = minimal.five_pair_solutions(L, R, method=m, rng=seed)
            log(f"  {m}: {time.perf_counter() - t0:.1f} s")
        union = verified_union(F, cv_sets, results.values())
        n_union = np.array([len(u) for u in union])
        rows = []
        for m in METHODS:
            B = results[m]
            strict = 0
            same_roots = 0
            at_tol = collections.Counter()
            reasons = collections.Counter()
            differ = []
            missed = spurious = 0
            truth_found = 0
            for p in range(count):
                ours = B.E[B.problem_E == p]
                ok, why = classify(ours, cv_sets[p], F[p])
                strict += ok
                for tol in SWEEP:
                    _, a, b = _match(ours, cv_sets[p], tol)
                    at_tol[tol] += not a and not b
                same_roots += ok or {k for k, v in why.items() if v} <= {"opencv_inaccurate"}
                reasons.update(why)
                if not ok:
                    differ.append(p)
                pr, mo, _ = _match(union[p], ours, SAME_ROOT_TOL)
                missed += len(mo)
                spurious += len(ours) - len(pr)
                if E_true[p] is not None:
                    truth_found += bool(len(ours)) and np.min(np.linalg.norm(ours - E_true[p], axis=(1, 2))) < 1e-9
            status = collections.Counter(B.status.astype(str))
            rows.append(dict(kind=kind, method=m, strict=strict, same_roots=same_roots, reasons=reasons, at_tol=at_tol,
                             missed=missed, spurious=spurious, roots=int(n_union.sum()), status=status,
                             truth=truth_found, truth_total=sum(e is not None for e in E_true), stats=B.stats,
                             differ=differ[:8]))
        # OpenCV's own rates against the union
        cv_missed = cv_spurious = 0
        for p in range(count):
            pe, ok = polish_essentials(F[p], cv_sets[p])
            pr, mo, mc = _match(union[p], pe[ok], SAME_ROOT_TOL)
            cv_missed += len(mo)
            cv_spurious += int(np.sum(~ok)) + len(mc)
        rows.append(dict(kind=kind, method="opencv", missed=cv_missed, spurious=cv_spurious, roots=int(n_union.sum()),
                         truth=sum(E_true[p] is not None and len(cv_sets[p]) > 0 and
                                   np.min(np.linalg.norm(cv_sets[p] - E_true[p], axis=(1, 2))) < 1e-6
                                   for p in range(count)),
                         truth_total=sum(e is not None for e in E_true)))
        hist = collections.Counter(n_union.tolist())
        summary.append((kind, rows, hist, count))
    # tables
    print("## Agreement with cv2.findEssentialMat on five points\n", file=out)
    print(f"Problems per kind: {count} (seed {seed}); equal = same set to {AGREE_TOL:g} (Frobenius, unit E, "
          "sign-aligned); same roots = equal once OpenCV's less accurate matrices are polished onto ours.\n", file=out)
    print("| kind | method | equal | same roots | opencv_inaccurate | opencv_missing | stereo_ro_missing | "
          "opencv_spurious | status | true pose found |", file=out)
    print("|---|---|---|---|---|---|---|---|---|---|", file=out)
    for kind, rows, _, n in summary:
        for row in rows:
            if row["method"] == "opencv":
                continue
            rs = row["reasons"]
            st = ", ".join(f"{k} {v}" for k, v in sorted(row["status"].items()))
            truth = f"{row['truth']}/{row['truth_total']}" if row["truth_total"] else "-"
            print(f"| {kind} | {row['method']} | {row['strict']}/{n} ({100 * row['strict'] / n:.1f} %) | "
                  f"{row['same_roots']}/{n} ({100 * row['same_roots'] / n:.1f} %) | {rs['opencv_inaccurate']} | "
                  f"{rs['opencv_missing']} | {rs['stereo_ro_missing']} | {rs['opencv_spurious']} | {st} | {truth} |",
                  file=out)
    print("\nCounts in the reason columns are essential matrices (summed over problems).\n", file=out)
    print("Equal sets at other tolerances (problems):\n", file=out)
    print("| kind | method | " + " | ".join(f"{t:g}" for t in SWEEP) + " | same roots |", file=out)
    print("|---|---|" + "---|" * (len(SWEEP) + 1), file=out)
    for kind, rows, _, n in summary:
        for row in rows:
            if row["method"] != "opencv":
                print(f"| {kind} | {row['method']} | " + " | ".join(f"{row['at_tol'][t]}" for t in SWEEP)
                      + f" | {row['same_roots']} |", file=out)
    print("", file=out)
    print("## Missed and spurious solutions against every verified root\n", file=out)
    print("Verified roots: the union of the three methods' solutions and OpenCV's matrices polished by Newton "
          "(each with residual <= 1e-10). Spurious: returned but not a root (or a repeat).\n", file=out)
    print("| kind | method | roots (E) | missed | missed rate | spurious | true pose found |", file=out)
    print("|---|---|---|---|---|---|---|", file=out)
    for kind, rows, _, n in summary:
        for row in rows:
            truth = f"{row['truth']}/{row['truth_total']}" if row["truth_total"] else "-"
            rate = row["missed"] / max(row["roots"], 1)
            print(f"| {kind} | {row['method']} | {row['roots']} | {row['missed']} | {100 * rate:.3f} % | "
                  f"{row['spurious']} | {truth} |", file=out)
    print("\n## Number of real solutions\n", file=out)
    print("Distinct real essential matrices per problem (the verified union); real solutions (q, d) up to "
          "sign are twice as many.\n", file=out)
    counts = sorted({k for _, _, h, _ in summary for k in h})
    print("| kind | " + " | ".join(f"{k} E ({2 * k} (q,d))" for k in counts) + " | odd |", file=out)
    print("|---|" + "---|" * (len(counts) + 1), file=out)
    for kind, _, hist, n in summary:
        odd = sum(v for k, v in hist.items() if k % 2)
        print(f"| {kind} | " + " | ".join(str(hist.get(k, 0)) for k in counts) + f" | {odd} |", file=out)
    print("\n## Continuation paths\n", file=out)
    print("| kind | paths tracked | steps per path | failed | jumps detected | retracked paths | restarts |",
          file=out)
    print("|---|---|---|---|---|---|---|", file=out)
    for kind, rows, _, n in summary:
        s = next(r for r in rows if r["method"] == "continuation")["stats"]
        print(f"| {kind} | {s['paths_tracked']} | {s['steps'] / max(s['paths_tracked'], 1):.1f} | "
              f"{s['failed_paths']} | {s['path_jumps']} | {s['retracks']} | {s['restarts']} |", file=out)
    print("", file=out)
    for kind, rows, _, n in summary:
        for row in rows:
            if row.get("differ"):
                log(f"  {kind} {row['method']}: first differing problems {row['differ']}")
    return summary


ABLATION = (
    ("iterate", "random starts, 32 per batch (default)", dict(method="iterate")),
    ("iterate", "random starts, 16 per batch", dict(method="iterate", starts=16)),
    ("iterate", "random starts, 8 per batch", dict(method="iterate", starts=8)),
    ("iterate", "random starts, one batch unless odd", dict(method="iterate", min_batches=1)),
    ("iterate", "random d (§2D, last paragraph)", dict(method="iterate", start_d="random")),
    ("iterate", "icosahedral group, 60 per batch", dict(method="iterate", start_strategy="group")),
    ("iterate", "hemisphere sampling, ~32 per batch", dict(method="iterate", start_strategy="hemisphere")),
    ("continuation", "10 paths, q/d symmetry (default)", dict(method="continuation")),
    ("continuation", "20 paths, no symmetry", dict(method="continuation", symmetric=False)),
    ("continuation", "10 paths + reverse tracking", dict(method="continuation", reverse_check=True)),
    ("continuation", "10 paths, no retracking", dict(method="continuation", max_retracks=0)),
    ("eigen", "action matrix", dict(method="eigen")),
)


def ablation(kinds, count, seed, out):
    """Options of the iteration (§2C-D) and the continuation (§3, App. C): missed roots and time."""
    rows = []
    for kind in kinds:
        L, R, _ = make_problems(kind, count, seed + 7)
        l, r, _ = minimal._check_input(L, R)
        F = minimal.bilinear_system(l, r)
        cv_sets = [opencv_essentials(L[p], R[p]) for p in range(count)]
        runs = []
        for method, name, kw in ABLATION:
            t0 = time.perf_counter()
            B = minimal.five_pair_solutions(L, R, rng=seed, **kw)
            runs.append((method, name, B, (time.perf_counter() - t0) / count))
            log(f"[ablation] {kind} {name}: {1e3 * runs[-1][3]:.2f} ms")
        union = verified_union(F, cv_sets, [b for _, _, b, _ in runs])
        total = sum(len(u) for u in union)
        for method, name, B, sec in runs:
            missed, probs = missed_count(union, B)
            incomplete = int(np.sum(B.status == "incomplete"))
            extra = ""
            if method == "iterate":
                extra = f"{np.mean([i['starts'] for i in B.info]):.0f} starts"
            elif method == "continuation":
                extra = (f"{B.stats['steps'] / max(B.stats['paths_tracked'], 1):.0f} steps/path, "
                         f"{B.stats['path_jumps']} jumps, {B.stats['reverse_mismatches']} reverse mismatches, "
                         f"{B.stats['retracks']} retracked")
            rows.append((kind, method, name, total, missed, probs, incomplete, sec, extra))
    print("## Options of the iteration and the continuation\n", file=out)
    print(f"{count} problems per kind (seed {seed + 7}); missed = verified roots (union of every run and of "
          "OpenCV's polished matrices) not returned; time batched, single-threaded.\n", file=out)
    print("| kind | method | variant | roots (E) | missed | problems missing one | incomplete | ms per problem | "
          "notes |", file=out)
    print("|---|---|---|---|---|---|---|---|---|", file=out)
    for kind, method, name, total, missed, probs, inc, sec, extra in rows:
        print(f"| {kind} | {method} | {name} | {total} | {missed} | {probs} | {inc} | {1e3 * sec:.2f} | {extra} |",
              file=out)
    print("", file=out)
    return rows


def _best_time(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def timing(count, seed, out, repeats=3):
    L, R, _ = make_problems("general", count, seed + 1)
    single_n = min(count, 50)
    rows = []
    t_cv = _best_time(lambda: [opencv_essentials(L[p], R[p]) for p in range(count)], repeats) / count
    rows.append(("cv2.findEssentialMat (5 points, RANSAC kernel)", t_cv, None))
    for m in METHODS + ("continuation, 20 paths", "continuation, reverse check"):
        kw = dict(method=m)
        if m == "continuation, 20 paths":
            kw = dict(method="continuation", symmetric=False)
        elif m == "continuation, reverse check":
            kw = dict(method="continuation", reverse_check=True)
        t_single = _best_time(lambda: [minimal.five_pair_solutions(L[p], R[p], rng=p, **kw)
                                       for p in range(single_n)], repeats) / single_n
        t_batch = _best_time(lambda: minimal.five_pair_solutions(L, R, rng=0, **kw), repeats) / count
        rows.append((m, t_single, t_batch))
        log(f"[timing] {m}: {1e3 * t_single:.2f} / {1e3 * t_batch:.3f} ms")
    # the hypothesis generator's fast path: action-matrix roots only (no checks, polish, members)
    t_single = _best_time(lambda: [minimal.essential_candidates(L[p], R[p]) for p in range(single_n)],
                          repeats) / single_n
    t_batch = _best_time(lambda: minimal.essential_candidates(L, R), repeats) / count
    rows.append(("essential_candidates (eigen roots, unpolished)", t_single, t_batch))
    print("## Time per problem\n", file=out)
    print(f"General scenes, {count} problems batched ({single_n} one per call), best of {repeats}, single-threaded "
          f"BLAS and OpenCV.\n", file=out)
    print("| solver | one problem per call (ms) | batched (ms per problem) | batched vs OpenCV |", file=out)
    print("|---|---|---|---|", file=out)
    for name, ts, tb in rows:
        if tb is None:
            print(f"| {name} | {1e3 * ts:.3f} | - | 1 |", file=out)
        else:
            print(f"| {name} | {1e3 * ts:.2f} | {1e3 * tb:.3f} | {tb / t_cv:.1f} x |", file=out)
    print("", file=out)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=1000, help="problems per scene kind (agreement)")
    ap.add_argument("--timing-problems", type=int, default=200)
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--sections", nargs="+", default=["agreement", "ablation", "timing"],
                    choices=["agreement", "ablation", "timing"])
    ap.add_argument("--ablation-problems", type=int, default=300)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--quick", action="store_true", help="20 problems per kind, 20 timing problems")
    args = ap.parse_args(argv)
    if args.quick:
        args.problems, args.timing_problems, args.ablation_problems = 20, 20, 20
    out = sys.stdout
    print(f"# bench_minimal ({datetime.date.today().isoformat()}, Python {platform.python_version()}, "
          f"NumPy {np.__version__}, OpenCV {cv2.__version__}, {platform.machine()})\n", file=out)
    if "agreement" in args.sections:
        agreement(args.kinds, args.problems, args.seed, out)
    if "ablation" in args.sections:
        ablation(args.kinds, args.ablation_problems, args.seed, out)
    if "timing" in args.sections:
        timing(args.timing_problems, args.seed, out)


if __name__ == "__main__":
    main()
