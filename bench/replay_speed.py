"""Replay speed and memory, in process: how many times faster than real time a recorded
inspection replays through the services' cores, and whether memory stays flat as recordings grow.

    python bench/replay_speed.py                      # 5 min and 1 h synthetic inspections
    python bench/replay_speed.py --durations 60 600 3600 --cores toy

The recordings are synthetic raw streams at the robot's rates (replay.synthetic: TVS and light
45 Hz each, encoders 20 Hz, IMU 50 Hz, battery and both board statuses 10 Hz; 190 messages a
second), written once into --cache. Each replay runs in its own process, so its peak resident
memory (getrusage) is its own. --cores real uses whatever services/<name>/core.py holds in this
checkout; --cores toy the test suite's toy cores (tests/replay/toy_cores.py), which do real work
of the same shape (ring assembly, a seeded RANSAC, defect revisions) while real cores are missing.
The factor is quoted against wall time and against the replay's own CPU time: on a shared
machine the second is the one that says what the code costs.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def vm_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def child(path: str, cores: str, out: str, per_stage: bool = False) -> None:
    if cores == "toy":
        sys.path.insert(0, str(ROOT / "tests" / "replay"))
        import toy_cores

        toy_cores.install()
    from replay.inprocess import replay_in_process
    from replay.plan import ReplayPlan, recorded_settings

    plan = ReplayPlan.make(settings=recorded_settings(path))  # as `pipescan replay` does
    stages = StageClock() if per_stage else None
    if stages is not None:
        stages.install()
    rss_before = vm_rss_mb()
    wall, cpu = time.perf_counter(), time.process_time()
    result = replay_in_process(path, out, plan)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    p = result.progress
    print(json.dumps({"messages_in": p.messages_in, "messages_out": p.messages_out, "sim_s": p.sim_s,
                      "wall_s": wall, "cpu_s": cpu, "rss_before_mb": rss_before, "services": plan.services,
                      "stages": stages.table() if stages is not None else None}))


class StageClock:
    """CPU time per stage of an in-process replay: each core's on_message (its own compute only:
    downstream delivery happens after it returns), the input decode and the recording writer.
    Everything else (reading and ordering the file, stamp merges, the hosts' bookkeeping) is the
    remainder. Costs one process_time() pair per call."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def wrap(self, name: str, fn):
        clock = time.process_time
        cpu, calls = self.cpu, self.calls
        cpu.setdefault(name, 0.0)
        calls.setdefault(name, 0)

        def timed(*args, **kwargs):
            t = clock()
            try:
                out = fn(*args, **kwargs)
                return list(out) if name.startswith("core ") else out
            finally:
                cpu[name] += clock() - t
                calls[name] += 1
        return timed

    def install(self) -> None:
        import pipescan.inprocess as inprocess
        import replay.inprocess as rinprocess
        from services.archiver.writer import RecordingWriter

        make_core = inprocess.make_core

        def timed_make_core(name, settings=None):
            core = make_core(name, settings)
            core.on_message = self.wrap(f"core {name}", core.on_message)
            return core
        inprocess.make_core = timed_make_core
        rinprocess.decode = self.wrap("decode inputs", rinprocess.decode)
        RecordingWriter.add_message = self.wrap("writer (json, views, zstd)", RecordingWriter.add_message)

    def table(self) -> list[tuple[str, int, float]]:
        return [(name, self.calls[name], self.cpu[name]) for name in self.cpu]


SYNTHETIC_VERSION = 2  # 2: the recording carries the procedure it follows (no alignment turn)


def ensure_recording(cache: Path, seconds: float) -> Path:
    from replay.synthetic import SyntheticInspection, write_recording

    # the version in the name: a recording written by an older replay.synthetic is not reused
    path = cache / f"synthetic-v{SYNTHETIC_VERSION}-{int(seconds)}s.mcap"
    if not path.exists():
        t = time.perf_counter()
        n = write_recording(path.with_suffix(".part"), SyntheticInspection(duration_s=seconds, dent_every_m=0.5))
        path.with_suffix(".part").rename(path)
        print(f"  wrote {path.name}: {n} messages in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return path


def measure(path: Path, cores: str, out: Path, per_stage: bool = False) -> dict:
    proc = subprocess.Popen([sys.executable, __file__, "--child", str(path), "--cores", cores, "--out", str(out)]
                            + (["--per-stage"] if per_stage else []),
                            stdout=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    stdout = proc.stdout.read() if proc.stdout else ""
    if proc.returncode != 0:
        raise SystemExit(f"replay of {path} failed ({proc.returncode})")
    row = json.loads(stdout.strip().splitlines()[-1])
    row["peak_rss_mb"] = usage.ru_maxrss / 1024  # KiB on Linux
    row["recording_mb"] = path.stat().st_size / 1e6
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[300.0, 3600.0], metavar="SECONDS",
                        help="sensor-time lengths of the synthetic inspections (default: 5 min and 1 h)")
    parser.add_argument("--cores", choices=["real", "toy"], default="real")
    parser.add_argument("--cache", default=str(ROOT / "runs" / "bench-replay"), help="where the recordings are kept")
    parser.add_argument("--per-stage", action="store_true",
                        help="also time each core, the decode and the writer (CPU s per stage, per recording)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.cores, args.out, args.per_stage)
        return 0
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    rows = []
    for seconds in args.durations:
        path = ensure_recording(cache, seconds)
        row = measure(path, args.cores, cache / f"replay-{int(seconds)}s-{args.cores}.mcap", args.per_stage)
        rows.append((seconds, row))
    print(f"in-process replay, cores: {args.cores} ({', '.join(rows[0][1]['services'])})")
    head = (f"{'recording':>10} {'MB':>7} {'msgs in':>9} {'msgs out':>9} {'wall s':>8} {'cpu s':>8} "
            f"{'x real (wall)':>13} {'x real (cpu)':>12} {'peak RSS MB':>11} {'RSS at start':>12}")
    print(head)
    print("-" * len(head))
    for seconds, r in rows:
        label = f"{seconds / 60:.0f} min" if seconds < 3600 else f"{seconds / 3600:.1f} h"
        print(f"{label:>10} {r['recording_mb']:>7.1f} {r['messages_in']:>9} {r['messages_out']:>9} "
              f"{r['wall_s']:>8.1f} {r['cpu_s']:>8.1f} {r['sim_s'] / r['wall_s']:>13.0f} "
              f"{r['sim_s'] / r['cpu_s']:>12.0f} {r['peak_rss_mb']:>11.0f} {r['rss_before_mb']:>12.0f}")
    for seconds, r in rows:
        if not r.get("stages"):
            continue
        print(f"\nCPU per stage, {seconds:.0f} s recording ({r['cpu_s']:.1f} s CPU in all, "
              f"{r['messages_in']} messages in):")
        print(f"{'stage':<34}{'calls':>9}{'cpu s':>9}{'us/call':>9}{'share':>7}{'x real alone':>13}")
        timed = 0.0
        for name, calls, cpu in sorted(r["stages"], key=lambda x: -x[2]):
            timed += cpu
            print(f"{name:<34}{calls:>9}{cpu:>9.2f}{cpu / max(calls, 1) * 1e6:>9.1f}{cpu / r['cpu_s']:>7.0%}"
                  f"{r['sim_s'] / max(cpu, 1e-9):>13.0f}")
        rest = r["cpu_s"] - timed
        print(f"{'the rest (read, order, merge, host)':<34}{r['messages_in']:>9}{rest:>9.2f}"
              f"{rest / max(r['messages_in'], 1) * 1e6:>9.1f}{rest / r['cpu_s']:>7.0%}{r['sim_s'] / max(rest, 1e-9):>13.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
