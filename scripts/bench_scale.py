"""Scale: many pairs of one rig on the local pool and on a Dask cluster; the client's memory; the pooled pose.

Synthetic matches (no images: the costs of interest are scheduling and pooling): every pair
of one rig sees its own ~200 random points (a 1280x960 pinhole camera, depth 3-8 baselines,
0.5 px noise) and is solved by the per-pair pipeline (LO-RANSAC + Horn + the OpenCV
comparison, ``matches.npz`` and ``result.json`` in its folder) on the executor's workers; the
parent keeps 14 numbers a pair (streaming the records to ``records.jsonl``), then pools all
pairs by reduction on the same workers (:mod:`stereo_ro.reduction`). Each (N, executor) runs
in a fresh process whose peak resident memory (``ru_maxrss``) is the client's peak.

Executors: ``local`` (the process pool, 2 processes) and ``cluster`` (``dask scheduler`` and
``dask worker --nworkers 2 --nthreads 1`` in their own processes on 127.0.0.1). At N <= 1000 the
pooled pose is compared with the in-memory pooled solve (:func:`stereo_ro.rig.pool_pairs`,
and the same converged by SciPy's LM on all rays stacked). The scheduler's overhead per task
is measured with empty tasks, and the bytes a pair puts on the wire from pickled tasks and
results.

    python scripts/bench_scale.py --pairs 100 1000            # both executors
    python scripts/bench_scale.py --pairs 100 1000 --light --max-flagged-fraction 0
    nice -n 10 python scripts/bench_scale.py --pairs 100 10000 --lighter --max-flagged-fraction 0 --no-reference

Targets (issue 19): the client's peak memory flat in N (within 50 MiB from 10^2 to 10^4), the
cluster's throughput within 1.3x of the local pool's, identical poses from both.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RAYS = 200
SIGMA_PX = 0.5
SIZE = (1280, 960)
K = np.array([[800.0, 0.0, 639.5], [0.0, 800.0, 479.5], [0.0, 0.0, 1.0]])
OMEGA = np.array([0.01, -0.04, 0.02])  # the rig's rotation vector, radians
T = np.array([-1.0, 0.03, 0.05])


def _camera():
    from stereo_ro.camera import Camera

    return Camera(K, [], SIZE)


def _points(k, seed):
    """~RAYS matches of pair ``k``: random points seen by the rig, 0.5 px noise."""
    from stereo_ro.geometry import exp_so3
    from stereo_ro.scene import project

    rng = np.random.default_rng([seed, k])
    R, t = exp_so3(OMEGA), T / np.linalg.norm(T)
    n = int(RAYS * 1.6)
    uv = rng.uniform([0, 0], SIZE, size=(n, 2))
    depth = rng.uniform(3.0, 8.0, size=n)
    X = depth[:, None] * (np.c_[uv, np.ones(n)] @ np.linalg.inv(K).T)
    Xr = X @ R.T + t
    pr = project(K, Xr)
    keep = (Xr[:, 2] > 0) & np.all((pr >= 0) & (pr < SIZE), axis=1)
    pl, pr = uv[keep][:RAYS], pr[keep][:RAYS]
    return pl + SIGMA_PX * rng.standard_normal(pl.shape), pr + SIGMA_PX * rng.standard_normal(pr.shape)


def synthetic_pair(name, k, folder, seed):
    """One pair: ~RAYS visible random points of the rig, solved into ``folder``; a compact summary."""
    from stereo_ro.errors import InputError
    from stereo_ro.pipeline import _run

    pl, pr = _points(k, seed)
    cam = _camera()
    try:
        r = _run(pl, pr, cam, cam, out_dir=folder, baseline_mm=None, rng=seed, overwrite=True,
                 inputs={"synthetic": k}, timings={}, report=False)
    except InputError as exc:
        return name, None, str(exc)
    keep = {key: r.get(key) for key in ("status", "sigma_px", "R", "t", "inliers", "matches", "rms_px")}
    return name, keep, None


def _peak_mib():
    """This process's peak resident memory, MiB: VmHWM (ru_maxrss would carry the forking parent's over exec)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def light_pair(name, k, folder, seed, solve=True):
    """:func:`synthetic_pair` without the search, the robust estimator and the OpenCV comparison:
    the weighted refinement of all matches from the rig's pose (``solve``; else the rig's pose is
    the pair's), ``matches.npz`` and ``result.json``. For N = 10^4 on a shared 2-core machine: the
    costs of interest are the scheduler's and the pooling's, not the per-pair work's."""
    from stereo_ro.geometry import exp_so3
    from stereo_ro.pipeline import _write_matches, plain
    from stereo_ro.solver import relative_orientation

    pl, pr = _points(k, seed)
    R, t, rms = exp_so3(OMEGA), T / np.linalg.norm(T), None
    if solve:
        cam = _camera()
        rl, jl = cam.pixels_to_rays(pl)
        rr, jr = cam.pixels_to_rays(pr)
        ro = relative_orientation(rl, rr, ray_jacobian_left=jl, ray_jacobian_right=jr, sigma_left=SIGMA_PX,
                                  sigma_right=SIGMA_PX, initial_pose=(R, t))
        R, t, rms = ro.R, ro.t, ro.rms_px
    rec = {"format": "stereo_ro.result", "status": "ok", "sigma_px": SIGMA_PX, "R": R, "t": t,
           "inliers": len(pl), "matches": len(pl), "rms_px": rms}
    tmp = Path(f"{folder}.tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    _write_matches(tmp / "matches.npz", pl, pr, np.ones(len(pl), bool), None)
    (tmp / "result.json").write_text(json.dumps(plain(rec)))
    shutil.rmtree(folder, ignore_errors=True)
    os.rename(tmp, folder)
    return name, plain(rec), None


def run_one(n, kind, address, out, seed=0, light="full", max_flagged_fraction=0.5):
    """One measured run in this process: the pairs, then the pooled solve. Returns a dict."""
    from stereo_ro.executors import DaskExecutor, LocalExecutor
    from stereo_ro.reduction import pool_by_reduction
    from stereo_ro.reduction_tasks import FolderSource

    out = Path(out)
    (out / "pairs").mkdir(parents=True, exist_ok=True)
    start_mib = _peak_mib()
    ex = LocalExecutor(2) if kind == "local" else DaskExecutor(address)
    # The round trips of the pooled solve: executor.map calls (one per evaluation or round of
    # tests) and the tasks they send.
    trips = {"map_calls": 0, "map_tasks": 0}
    inner_map = ex.map

    def counting_map(fn, tasks, **kw):
        tasks = list(tasks)
        trips["map_calls"] += 1
        trips["map_tasks"] += len(tasks)
        return inner_map(fn, tasks, **kw)

    ex.map = counting_map
    names = [f"pair_{k:06d}" for k in range(n)]
    Rs = np.full((n, 3, 3), np.nan)
    ts = np.full((n, 3), np.nan)
    sig = np.zeros(n)
    inl = np.zeros(n, dtype=np.int64)
    ok = np.zeros(n, dtype=bool)
    with ex, open(out / "records.jsonl", "w", encoding="utf-8") as log:
        def finish(result):
            name, rec, err = result
            k = int(name.rsplit("_", 1)[1])
            log.write(json.dumps({"name": name, "record": rec, "error": err}) + "\n")
            if rec is not None and rec["status"] in ("ok", "near_planar", "low_parallax") and rec["sigma_px"]:
                Rs[k], ts[k], sig[k], inl[k], ok[k] = rec["R"], rec["t"], rec["sigma_px"], rec["inliers"], True

        t0 = time.perf_counter()
        task = synthetic_pair if light == "full" else light_pair
        extra = (light == "light",) if light != "full" else ()
        ex.run_tasks(task, ((names[k], k, str(out / "pairs" / names[k]), seed) + extra for k in range(n)), finish,
                     total=n)
        t1 = time.perf_counter()
        use = np.flatnonzero(ok)
        source = FolderSource(ex, [(str(out / "pairs" / names[k]), sig[k]) for k in use], (_camera(), _camera()))
        pooled = pool_by_reduction(source, [names[k] for k in use], inl[use], sig[use],
                                   [(Rs[k], ts[k]) for k in use], max_flagged_fraction=max_flagged_fraction)
        t2 = time.perf_counter()
    s = pooled.solution
    from stereo_ro.executors import batch_size

    pair_tasks = n if kind == "local" else -(-n // batch_size(n, ex.workers))
    return {"n": n, "executor": kind, "pair_tasks": pair_tasks, **trips, "pairs_s": t1 - t0, "pool_s": t2 - t1, "usable": int(ok.sum()),
            "flagged": len(pooled.flagged), "evaluations": pooled.info["evaluations"], "rounds": pooled.info["rounds"],
            "R": [float(x).hex() for x in s.R.ravel()], "t": [float(x).hex() for x in s.t],
            "rotation_sigma_deg": s.rotation_sigma_deg, "start_mib": start_mib, "peak_mib": _peak_mib()}


def reference(out, max_flagged_fraction=0.5):
    """The in-memory pooled solve on the same pairs (every pair's inlier rays in this process), with
    the run's flagging rule (else the two solves may pool different pairs)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_reduction import in_memory_converged  # the test's converged reference

    from stereo_ro.reduction_tasks import load_pair_rays
    from stereo_ro.rig import PairObservations, pool_pairs

    obs = []
    for line in (Path(out) / "records.jsonl").read_text().splitlines():
        r = json.loads(line)
        rec = r["record"]
        if rec is None or rec["status"] not in ("ok", "near_planar", "low_parallax") or not rec["sigma_px"]:
            continue
        rays = load_pair_rays(Path(out) / "pairs" / r["name"], (_camera(), _camera()))
        obs.append(PairObservations(r["name"], *rays, rec["sigma_px"], np.asarray(rec["R"]), np.asarray(rec["t"])))
    obs.sort(key=lambda o: o.name)
    t0 = time.perf_counter()
    ref = pool_pairs(obs, rng=0, max_flagged_fraction=max_flagged_fraction)
    seconds = time.perf_counter() - t0
    R, t = in_memory_converged([o for o in obs if o.name in set(ref.used)], ref.solution.R, ref.solution.t)
    return ref, R, t, seconds


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_cluster(workdir):
    """``dask scheduler`` and ``dask worker`` (2 processes, 1 thread each) on 127.0.0.1."""
    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    logs = open(Path(workdir) / "cluster.log", "w")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=logs, stderr=logs, env=env)]
    time.sleep(2.0)
    procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1", "--host",
                                   "127.0.0.1", "--no-dashboard", "--memory-limit", "0"],
                                  stdout=logs, stderr=logs, env=env))
    from distributed import Client

    with Client(address, timeout=60) as c:
        c.wait_for_workers(2, timeout=120)
    return address, procs, logs


def stop_cluster(procs, logs):
    for p in reversed(procs):
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
    logs.close()


def _noop(x):
    return x


def scheduler_overhead(address, tasks=2000):
    """Seconds per empty task through the scheduler (submit, run, gather), and through the local pool."""
    from concurrent.futures import ProcessPoolExecutor

    from distributed import Client

    with Client(address) as c:
        c.gather(c.map(_noop, range(50), pure=False))  # warm
        t0 = time.perf_counter()
        c.gather(c.map(_noop, range(tasks), pure=False))
        dask_s = (time.perf_counter() - t0) / tasks
    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_noop, range(50)))
        t0 = time.perf_counter()
        list(pool.map(_noop, range(tasks)))
        local_s = (time.perf_counter() - t0) / tasks
    return dask_s, local_s


def wire_bytes(out):
    """Pickled bytes of one pair's task and result, and of a reduction chunk's task and result (64 pairs)."""
    from stereo_ro.reduction import PairSums

    folder = next((Path(out) / "pairs").iterdir())
    task = ("pair_000000", 0, str(folder), 0)
    line = json.loads((Path(out) / "records.jsonl").read_text().splitlines()[0])
    result = (line["name"], line["record"], line["error"])
    chunk = ([(str(folder), 0.5)] * 64, (_camera(), _camera()), np.eye(3), np.ones(3) / 3 ** 0.5, np.zeros((3, 2)),
             True)
    return {"pair_task": len(pickle.dumps(task)), "pair_result": len(pickle.dumps(result)),
            "reduce_task_64": len(pickle.dumps(chunk)), "reduce_result": len(pickle.dumps(PairSums.zero()))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--executors", nargs="+", default=["local", "cluster"], choices=["local", "cluster"])
    ap.add_argument("--no-reference", action="store_true", help="Skip the in-memory comparison.")
    ap.add_argument("--light", action="store_true",
                    help="Per pair the weighted refinement of all matches from the rig's pose only (no search, no "
                         "robust estimator, no OpenCV comparison).")
    ap.add_argument("--lighter", action="store_true",
                    help="Per pair no solve at all: the matches and a record with the rig's pose (the client's "
                         "memory and the scheduling at N = 10^4 on a loaded machine).")
    ap.add_argument("--max-flagged-fraction", type=float, default=0.5,
                    help="Of the pooled solve (0: no flagging rounds, one round of pair tests).")
    ap.add_argument("--one", nargs=6, metavar=("N", "KIND", "ADDRESS", "OUT", "LIGHT", "FLAG"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        n, kind, address, out, light, flag = args.one
        print(json.dumps(run_one(int(n), kind, address, out, light=light, max_flagged_fraction=float(flag))))
        return
    work = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    cluster = None
    rows = []
    try:
        if "cluster" in args.executors:
            cluster = start_cluster(work)
            overhead = scheduler_overhead(cluster[0])
            print(f"scheduler overhead per empty task: dask {overhead[0] * 1e3:.2f} ms, "
                  f"local pool {overhead[1] * 1e3:.3f} ms")
        for n in args.pairs:
            results = {}
            for kind in args.executors:
                out = work / f"{kind}_{n}"
                address = cluster[0] if kind == "cluster" else "-"
                proc = subprocess.run([sys.executable, __file__, "--one", str(n), kind, address, str(out),
                                       "lighter" if args.lighter else "light" if args.light else "full",
                                       str(args.max_flagged_fraction)],
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    print(proc.stderr[:4000], "\n...\n", proc.stderr[-2000:], file=sys.stderr)
                    print(f"N={n:6d} {kind:8s} FAILED (exit {proc.returncode})", flush=True)
                    continue
                r = json.loads(proc.stdout.strip().splitlines()[-1])
                results[kind] = r
                rows.append(r)
                print(f"N={n:6d} {kind:8s} pairs {r['pairs_s']:8.1f} s ({r['pairs_s'] / n * 1e3:6.1f} ms/pair)  "
                      f"pool {r['pool_s']:6.1f} s ({r['evaluations']} reductions, {r['rounds']} rounds)  "
                      f"tasks {r['pair_tasks']} + {r['map_tasks']} in {r['map_calls']} maps  "
                      f"client peak {r['peak_mib']:6.1f} MiB (at start {r['start_mib']:.1f})  "
                      f"usable {r['usable']}, flagged {r['flagged']}", flush=True)
            if not results:
                continue
            if len(results) == 2:
                a, b = results["local"], results["cluster"]
                same = a["R"] == b["R"] and a["t"] == b["t"]
                print(f"N={n:6d} identical poses local vs cluster: {same}; cluster/local wall "
                      f"{(b['pairs_s'] + b['pool_s']) / (a['pairs_s'] + a['pool_s']):.2f}x", flush=True)
            if not args.no_reference and n <= 1000:
                from stereo_ro.geometry import direction_angle, rotation_angle

                kind = next(iter(results))
                r = results[kind]
                R = np.array([float.fromhex(x) for x in r["R"]]).reshape(3, 3)
                t = np.array([float.fromhex(x) for x in r["t"]])
                ref, Rc, tc, seconds = reference(work / f"{kind}_{n}", args.max_flagged_fraction)
                print(f"N={n:6d} reduction vs in-memory converged: rotation {rotation_angle(R, Rc):.2e} rad, "
                      f"baseline {direction_angle(t, tc):.2e} rad; vs pool_pairs as it stops: "
                      f"{rotation_angle(R, ref.solution.R):.2e} / {direction_angle(t, ref.solution.t):.2e} rad "
                      f"(its 1-sigma {np.deg2rad(ref.solution.rotation_sigma_deg):.2e} rad; pool_pairs "
                      f"{seconds:.1f} s in memory)", flush=True)
        if "cluster" in args.executors and rows:
            print("wire bytes:", wire_bytes(work / f"{args.executors[0]}_{args.pairs[0]}"))
    finally:
        if cluster is not None:
            stop_cluster(*cluster[1:])
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
