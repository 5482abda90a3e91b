"""`pipescan analyze` throughput and peak memory on large synthetic clouds.

    python bench/analyze_throughput.py [--sizes 500000,1000000,2000000] [--jobs 1,2] [--repeat 3] [--keep DIR] [--phases]

Each cloud: 609.6 mm pipe, rings every 5 mm with 1 mm point spacing (1915 points a ring), 0.3 mm
noise, 0.3 % spurious returns, one defect of every Table 1 type a metre; written as a binary
PLY (float x, y, z, light; int ring) and analysed by the real command in a fresh process:
the time is the whole command (start-up and file read included). Memory: the peak resident set
of the command (getrusage of the child; its --jobs are threads) and the peak proportional set
size of its process tree (sampled from /proc every 10 ms; the same figure unless something
forks). Each size and `--jobs` value runs `--repeat` times; the table shows the run with the
least wall time and, separately, the least CPU time (user + system: on a shared machine the
wall time holds other processes' load, the CPU time does not), and the 1-minute load average
before the runs of each row. The reports of every --jobs value must be byte-identical.
`--phases` then runs the largest cloud once more in-process with a CPU-time breakdown by stage
(start-up, file read, checks, ring grouping, point tables, segmenter, circle fits inside it,
classifier, report).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))



def make_cloud(points: int, seed: int = 1):
    from tests.analysis.synthetic import DefectSpec, PipeSpec, generate

    per_ring = 1915
    length_m = points / per_ring * 0.005
    defects = []
    for k in range(int(length_m)):
        x = k + 0.1
        defects += [DefectSpec("corrosion", x + 0.0, 45.0, 0.5, 50.0, 40.0),
                    DefectSpec("weld_failure", x + 0.15, 0.0, -2.0, 10.0, 0.0),
                    DefectSpec("perforation", x + 0.3, 300.0, 0.0, 0.0, 10.0, light=0.5),
                    DefectSpec("crack", x + 0.45, 120.0, 3.0, 20.0, 2.0, angle_deg=10.0),
                    DefectSpec("manufacturing_defect", x + 0.6, 200.0, 3.0, 50.0, 0.0),
                    DefectSpec("deformation", x + 0.8, 0.0, -20.0, 80.0, 60.0)]
    spec = PipeSpec(diameter_mm=609.6, length_m=length_m, noise_mm=0.3, point_spacing_mm=1.0,
                    defects=tuple(defects))
    return generate(spec, seed)


def write_ply(path: Path, cloud) -> None:
    data = np.empty(len(cloud), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("light", "<f4"), ("ring", "<i4")])
    data["x"], data["y"], data["z"] = cloud.xyz.T
    data["light"], data["ring"] = cloud.light, cloud.ring
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
              "property float z\nproperty float light\nproperty int ring\nend_header\n" % len(cloud))
    path.write_bytes(header.encode() + data.tobytes())


def _tree(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            todo += [int(c) for c in Path(f"/proc/{p}/task/{p}/children").read_text().split()]
        except OSError:
            pass
    return out


def _pss_kib(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


class TreeMemory(threading.Thread):
    """Peak PSS of a process and its descendants, sampled."""

    def __init__(self, pid: int, period_s: float = 0.01) -> None:
        super().__init__(daemon=True)
        self.pid, self.period_s, self.peak_kib, self.stop = pid, period_s, 0, threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            self.peak_kib = max(self.peak_kib, sum(_pss_kib(p) for p in _tree(self.pid)))
            self.stop.wait(self.period_s)


def ply_points(path: Path) -> int:
    with open(path, "rb") as fh:
        for line in fh:
            if line.startswith(b"element vertex"):
                return int(line.split()[2])
            if line.startswith(b"end_header"):
                break
    raise SystemExit(f"{path}: no vertex count in its header")


def run(ply: Path, out: Path, jobs: int) -> tuple[float, float, float, float]:
    """(wall s, peak RSS MiB, CPU s, peak PSS of the process tree MiB)"""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "pipescan", "analyze", str(ply), "--nominal-diameter-mm", "609.6",
                             "--out", str(out), "--quiet", "--jobs", str(jobs)], cwd=ROOT, env=env,
                            stderr=subprocess.PIPE)
    mem = TreeMemory(proc.pid)
    mem.start()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    mem.stop.set()
    mem.join()
    err = proc.stderr.read().decode() if proc.stderr else ""
    if status != 0:
        raise SystemExit(f"analyze failed: {err}")
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime, mem.peak_kib / 1024.0


PHASES = [  # (module, attribute, label): the stages of `pipescan analyze`, timed by wrapping
    ("pipescan.analysis.cloudio", "read_cloud", "file read (cloudio.read_cloud)"),
    ("pipescan.analysis.offline", "check_cloud", "checks (offline.check_cloud)"),
    ("pipescan.analysis.offline", "ring_ids", "ring grouping (offline.ring_ids)"),
    ("pipescan.analysis.offline", "_order", "ring and scan order (offline._order)"),
    ("services.segmenter.core", "fit_circles", "  circle fits (circle.fit_circles)"),
    ("services.segmenter.core.Core", "segment_many", "segmenter (segment_many, fits included)"),
    ("services.defect_classifier.core.Core", "process_many", "classifier (process_many)"),
    ("services.defect_classifier.core.Core", "on_finish", "classifier (on_finish)"),
    ("pipescan.analysis.summary.RingStats", "add", "ring table (summary.RingStats.add)"),
    ("pipescan.analysis.offline", "build_report", "report model (summary.build_report)"),
    ("pipescan.analysis.summary", "report_json", "report JSON (summary.report_json)"),
]


def phase_run(argv: list[str]) -> None:
    """`pipescan analyze argv` in this process with CPU time per stage (a child of main)."""
    import importlib

    from pipescan.cli import build_parser

    parser = build_parser()
    # CPU time since the process started: the interpreter, this script and pipescan's imports
    totals: dict[str, float] = {"start-up (interpreter, imports, parser)": time.process_time()}

    def wrap(owner, name: str, label: str) -> None:
        f = getattr(owner, name)

        def timed(*a, **k):
            t0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                totals[label] = totals.get(label, 0.0) + time.process_time() - t0
        setattr(owner, name, timed)

    for mod, attr, label in PHASES:
        parts = mod.split(".")
        try:
            owner = importlib.import_module(mod)
        except ModuleNotFoundError:  # a class inside a module
            owner = getattr(importlib.import_module(".".join(parts[:-1])), parts[-1])
        wrap(owner, attr, label)
    import pipescan.analysis.offline as offline

    batches = offline.batches

    def timed_batches(*a, **k):  # a generator: time each chunk's production
        it = batches(*a, **k)
        while True:
            t0 = time.process_time()
            try:
                chunk = next(it)
            except StopIteration:
                return
            finally:
                totals["point tables (offline.batches)"] = (totals.get("point tables (offline.batches)", 0.0)
                                                            + time.process_time() - t0)
            yield chunk
    offline.batches = timed_batches
    args = parser.parse_args(argv)
    args.func(args)
    total = time.process_time()
    totals["other (core imports and set-up, analyse_cloud)"] = total - sum(
        v for k, v in totals.items() if not k.startswith("  "))
    print(f"{'stage':46} {'CPU s':>7} {'share':>6}")
    for label, v in sorted(totals.items(), key=lambda kv: -kv[1]):
        print(f"{label:46} {v:>7.3f} {100 * v / total:>5.1f}%")
    print(f"{'whole command':46} {total:>7.3f}   (indented: inside the stage above)")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--phase-run":
        phase_run(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="500000,1000000,2000000")
    ap.add_argument("--repeat", type=int, default=3, help="runs per size (the best is shown)")
    ap.add_argument("--jobs", default="1,2", help="values of analyze --jobs to run, comma-separated")
    ap.add_argument("--phases", action="store_true", help="CPU time by stage on the largest cloud")
    ap.add_argument("--keep", help="directory to keep the clouds and reports in (its clouds are reused)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    job_values = [int(j) for j in args.jobs.split(",")]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="pipescan-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    import hashlib
    import json

    rows = []
    digests: dict[int, set[str]] = {}
    for n in sizes:
        ply = work / f"cloud_{n}.ply"
        if ply.exists():  # kept from an earlier run (the cloud is a function of its size)
            n_points = ply_points(ply)
        else:
            cloud = make_cloud(n)
            n_points = len(cloud)
            write_ply(ply, cloud)
            del cloud
        for jobs in job_values:
            load = os.getloadavg()[0]
            out = work / f"report_{n_points}_j{jobs}.json"
            runs = [run(ply, out, jobs) for _ in range(args.repeat)]
            wall = min(r[0] for r in runs)
            cpu = min(r[2] for r in runs)
            report = json.loads(out.read_text())
            digests.setdefault(n_points, set()).add(hashlib.sha256(out.read_bytes()).hexdigest())
            rows.append((n_points, jobs, load, wall, cpu, max(r[1] for r in runs), max(r[3] for r in runs),
                         len(report["defects"]), report["pipe"]["rings"]))
    print(f"pipescan analyze, whole command (start-up and PLY read included), fresh process per run, best of "
          f"{args.repeat} (wall and CPU each), memory the largest of the runs; {os.cpu_count()} CPUs")
    print(f"{'points':>10} {'rings':>5} {'defects':>7} {'jobs':>4} {'load':>5} | {'wall s':>6} {'M pts/s':>7} | "
          f"{'CPU s':>6} {'M pts/CPU s':>11} | {'peak RSS MiB':>12} {'PSS MiB':>11} {'PSS MiB/M pts':>13}")
    for n, jobs, load, wall, cpu, rss, pss, nd, nr in rows:
        print(f"{n:>10,} {nr:>5} {nd:>7} {jobs:>4} {load:>5.2f} | {wall:>6.2f} {n / wall / 1e6:>7.2f} | "
              f"{cpu:>6.2f} {n / cpu / 1e6:>11.2f} | {rss:>12.0f} {pss:>11.0f} {pss / (n / 1e6):>13.0f}")
    print(f"load average after the runs: {os.getloadavg()[0]:.2f}")
    same = all(len(d) == 1 for d in digests.values())
    print("reports byte-identical across --jobs: " + ("yes" if same else "NO"))
    for jobs in job_values:
        mine = [r for r in rows if r[1] == jobs]
        if len(mine) >= 2:
            (n0, *_, p0, _, _), (n1, *_, p1, _, _) = mine[0], mine[-1]
            print(f"memory slope, --jobs {jobs}: {(p1 - p0) / ((n1 - n0) / 1e6):.0f} MiB (PSS) "
                  "per extra million points")
    if not same:
        raise SystemExit("reports differ between --jobs values")
    if args.phases:
        n = rows[-1][0]
        print(f"\nCPU time by stage, {n:,} points (one in-process run, --jobs 1)")
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        subprocess.run([sys.executable, __file__, "--phase-run", "analyze", str(work / f"cloud_{sizes[-1]}.ply"),
                        "--nominal-diameter-mm", "609.6", "--out", str(work / f"report_{n}_phases.json"), "--quiet",
                        "--jobs", "1"],
                       cwd=ROOT, env=env, check=True)


if __name__ == "__main__":
    main()
