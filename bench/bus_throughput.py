#!/usr/bin/env python3
"""Point batches through the typed bus layer between two processes on loopback, beside raw Zenoh
put/subscribe of the same point bytes, in the same run.

    make bench-bus                     # 16 KiB batches, 20000 messages, 3 rounds
    .venv/bin/python bench/bus_throughput.py --batch-kib 16 --count 20000 --repeat 3

Three paths, each its own pair of processes, all in one run, the same 16 KiB of packed points:

    raw          the typed path's encoded bytes put as they are with a plain Zenoh publisher; a
                 Python callback counts them (to_bytes, as the bus layer does)
    typed        TypedPublisher.put (sequence number, bus form: a packed frame, schemas/packed.py) ->
                 Zenoh -> Bus.typed_subscription: Zenoh's own FIFO, decode with full validation on
                 the consuming thread -> a column view (points["xyz_m"])
    typed-queue  the same publisher; a Zenoh callback puts the bytes on a queue that another Python
                 thread decodes (what ServiceNode's inbox does today)

Besides messages/s (wall clock, which the machine's other load moves) every row gives the CPU time
per message of each process, all threads counted: the steadier measure of what each path costs.
Each round runs the three paths back to back; the table shows each path's best round, and the
ratio is given both of those bests and as the median of the rounds' own ratios (raw and typed a
few seconds apart, so under the same load). The load average is printed with the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from pipescan.bus import Bus, BusConfig, free_tcp_endpoint  # noqa: E402
from schemas import PointBatch, PointTable, decode, encode  # noqa: E402

ROBOT = "bench"


MODES = ("raw", "typed", "typed-queue")
POINT_BYTES = 24 + 8 + 2 + 4 + 1 + 4  # xyz f8, stamp i8, index u2, light f4, flags u1, motion f4


def make_batch(batch_bytes: int) -> PointBatch:
    """A ring whose packed point table is `batch_bytes` long."""
    n = max(1, batch_bytes // POINT_BYTES)
    rng = np.random.default_rng(0)
    points = PointTable.from_columns(
        xyz_m=rng.normal(size=(n, 3)), stamp_ns=np.arange(n, dtype=np.int64),
        point_index=np.arange(n, dtype=np.uint16), light=np.zeros(n, np.float32),
        flags=np.zeros(n, np.uint8), motion_m=np.zeros(n, np.float32))
    return PointBatch(stamp_ns=1, scan_id=0, ring_id=0, pass_index=0, pass_kind="outbound", side="left",
                      points=points, sensor_origin_m=(0, 0, 0), sensor_rpy_rad=(0, 0, 0))


def subscriber(endpoint: str, mode: str, count: int) -> None:
    bus = Bus(BusConfig(listen=[endpoint], connect=[]), ROBOT)
    bus.open()
    done = threading.Event()
    state = {"n": 0, "bytes": 0, "t0": 0.0, "t1": 0.0, "points": 0, "c0": 0.0, "c1": 0.0}
    inbox: queue.SimpleQueue = queue.SimpleQueue()

    def on_raw(key: str, payload: bytes) -> None:
        if state["n"] == 0:
            state["t0"], state["c0"] = time.perf_counter(), time.process_time()
        state["n"] += 1
        state["bytes"] += len(payload)
        if state["n"] == count:
            state["t1"], state["c1"] = time.perf_counter(), time.process_time()
            done.set()

    def on_typed(key: str, payload: bytes) -> None:
        inbox.put(payload)

    def consume() -> None:
        while True:
            payload = inbox.get()
            if state["n"] == 0:
                state["t0"], state["c0"] = time.perf_counter(), time.process_time()
            msg = decode(payload, PointBatch)
            state["points"] += len(msg.points["xyz_m"])
            state["n"] += 1
            state["bytes"] += len(payload)
            if state["n"] == count:
                state["t1"], state["c1"] = time.perf_counter(), time.process_time()
                done.set()
                return

    def receive() -> None:
        sub = bus.typed_subscription("cloud/points")
        ready.set()
        while True:
            msg = sub.receive(timeout_s=120)
            if msg is None:
                return
            if state["n"] == 0:
                state["t0"], state["c0"] = time.perf_counter(), time.process_time()
            state["points"] += len(msg.points["xyz_m"])
            state["n"] += 1
            if state["n"] == count:
                state["t1"], state["c1"] = time.perf_counter(), time.process_time()
                state["bytes"] = count * len(encode(msg))
                done.set()
                return

    ready = threading.Event()
    if mode == "raw":
        bus.subscribe_raw(f"pipescan/{ROBOT}/raw_bench", on_raw)
    elif mode == "typed-queue":
        threading.Thread(target=consume, daemon=True).start()
        bus.subscribe_stream("cloud/points", on_typed)
    else:
        threading.Thread(target=receive, daemon=True).start()
        ready.wait(10)
    print("ready", flush=True)
    ok = done.wait(120)
    dt = state["t1"] - state["t0"] if ok else float("nan")
    # the first message starts the clock, so count-1 intervals were timed
    print(json.dumps({"mode": mode, "received": state["n"], "seconds": dt, "bytes": state["bytes"],
                      "points": state["points"], "sub_cpu_s": state["c1"] - state["c0"]}), flush=True)
    bus.close()


def publisher(endpoint: str, mode: str, count: int, batch_bytes: int) -> None:
    import zenoh

    bus = Bus(BusConfig(connect=[endpoint]), ROBOT)
    bus.open()
    time.sleep(0.5)  # let the subscription reach this session
    batch = make_batch(batch_bytes)
    cpu = time.process_time()
    if mode == "raw":
        pub = bus.session.declare_publisher(f"pipescan/{ROBOT}/raw_bench",
                                            congestion_control=zenoh.CongestionControl.BLOCK)
        data = encode(batch)  # the very bytes the typed path puts on the wire
        for _ in range(count):
            pub.put(data)
    else:
        pub = bus.publisher("cloud/points")
        for _ in range(count):
            pub.put(batch)
    cpu = time.process_time() - cpu
    print(json.dumps({"pub_cpu_s": cpu}), flush=True)
    time.sleep(1.0)
    bus.close()


def run_once(mode: str, count: int, batch_bytes: int) -> dict:
    endpoint = free_tcp_endpoint()
    me = [sys.executable, __file__]
    sub = subprocess.Popen(me + ["--role", "sub", "--mode", mode, "--endpoint", endpoint, "--count", str(count)],
                           stdout=subprocess.PIPE, text=True)
    assert sub.stdout is not None
    assert sub.stdout.readline().strip() == "ready"
    pub = subprocess.Popen(me + ["--role", "pub", "--mode", mode, "--endpoint", endpoint, "--count", str(count),
                                 "--batch-bytes", str(batch_bytes)], stdout=subprocess.PIPE, text=True)
    result = json.loads(sub.stdout.readline())
    result.update(json.loads(pub.communicate(timeout=60)[0].strip().splitlines()[-1]))
    sub.wait(60)
    result["msgs_per_s"] = (count - 1) / result["seconds"]
    result["points_per_s"] = result["msgs_per_s"] * (batch_bytes // POINT_BYTES)
    result["mib_per_s"] = result["msgs_per_s"] * batch_bytes / 2**20
    result["pub_cpu_us"] = result["pub_cpu_s"] / count * 1e6
    result["sub_cpu_us"] = result["sub_cpu_s"] / (count - 1) * 1e6
    return result


def components(batch_bytes: int, number: int = 20000) -> list[tuple[str, float]]:
    """In-process cost of each step the typed path adds, us per message (best of 5)."""
    import timeit

    from schemas.codec import decoder_for, encode_framed, encoder_for, stamped_encoder_for, with_seq

    batch = with_seq(make_batch(batch_bytes), 1)
    packed, framed = encode(batch), encode_framed(batch)
    encode_one, decode_one = encoder_for(PointBatch), decoder_for(PointBatch)
    encode_stamped = stamped_encoder_for(PointBatch)
    steps = [
        ("encode with seq (what a publisher sends)", lambda: encode_stamped(batch, 2)),
        ("with_seq + encode (before: a stamped copy)", lambda: encode_one(with_seq(batch, 2))),
        ("encode, packed frame", lambda: encode_one(batch)),
        ("encode, JSON-header frame (before)", lambda: encode_framed(batch)),
        ("decode, packed frame (validated)", lambda: decode_one(packed)),
        ("decode, JSON-header frame (before)", lambda: decode(framed, PointBatch)),
        ("column view points['xyz_m']", lambda: batch.points["xyz_m"]),
        ("copy of the payload (to_bytes's share)", lambda: bytes(bytearray(packed))),
    ]
    return [(name, min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6) for name, fn in steps]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=["main", "sub", "pub"], default="main")
    ap.add_argument("--mode", choices=MODES, default="typed")
    ap.add_argument("--endpoint")
    ap.add_argument("--count", type=int, default=20000)
    ap.add_argument("--batch-kib", type=float, default=16)
    ap.add_argument("--batch-bytes", type=int)
    ap.add_argument("--repeat", type=int, default=3, help="rounds (each runs every path once)")
    ap.add_argument("--json", help="also write every run's figures to this file")
    ap.add_argument("--no-components", action="store_true", help="skip the in-process cost of each step")
    args = ap.parse_args()
    batch_bytes = args.batch_bytes or int(args.batch_kib * 1024)
    if args.role == "sub":
        subscriber(args.endpoint, args.mode, args.count)
        return 0
    if args.role == "pub":
        publisher(args.endpoint, args.mode, args.count, batch_bytes)
        return 0
    rows = []
    load_before = os.getloadavg()
    for _ in range(args.repeat):
        for mode in MODES:
            rows.append(run_once(mode, args.count, batch_bytes))
    load_after = os.getloadavg()
    best = {m: max((r for r in rows if r["mode"] == m), key=lambda r: r["msgs_per_s"]) for m in MODES}
    print(f"point batches of {batch_bytes} B of packed arrays ({batch_bytes // POINT_BYTES} points), {args.count} messages, "
          f"best of {args.repeat}, 2 processes on loopback, cpus={os.cpu_count()}, "
          f"load average {load_before[0]:.2f} before, {load_after[0]:.2f} after")
    print(f"{'path':<12}{'msgs/s':>12}{'points/s':>14}{'MiB/s':>10}{'wire B/msg':>12}"
          f"{'pub cpu us/msg':>16}{'sub cpu us/msg':>16}")
    for mode in MODES:
        r = best[mode]
        print(f"{mode:<12}{r['msgs_per_s']:>12.0f}{r['points_per_s']:>14.0f}{r['mib_per_s']:>10.1f}"
              f"{r['bytes'] / r['received']:>12.0f}{r['pub_cpu_us']:>16.1f}{r['sub_cpu_us']:>16.1f}")
    ratio = best["typed"]["msgs_per_s"] / best["raw"]["msgs_per_s"]
    print(f"typed / raw throughput: {ratio:.2f}   (typed-queue / raw: "
          f"{best['typed-queue']['msgs_per_s'] / best['raw']['msgs_per_s']:.2f})")
    rounds = [{r["mode"]: r for r in rows[k:k + len(MODES)]} for k in range(0, len(rows), len(MODES))]
    per_round = sorted(r["typed"]["msgs_per_s"] / r["raw"]["msgs_per_s"] for r in rounds)
    print(f"typed / raw per round: {' '.join(f'{x:.2f}' for x in per_round)}   median {statistics.median(per_round):.2f}")
    for mode in MODES:
        by_round = " ".join(f"{r[mode]['msgs_per_s']:.0f}" for r in rounds)
        print(f"  {mode:<12} msgs/s by round: {by_round}")
    # CPU per message (all threads of each process, Zenoh's included) is what the code costs; on a
    # shared machine it is steadier than wall-clock rates. The slower side bounds the rate.
    cpu = {m: max(best[m]["pub_cpu_us"], best[m]["sub_cpu_us"]) for m in MODES}
    print(f"typed / raw by CPU per message of the busier process: {cpu['raw'] / cpu['typed']:.2f}")
    steps = [] if args.no_components else components(batch_bytes)
    if steps:
        print("in process, us per message (best of 5; the same load inflates these):")
        for name, us in steps:
            print(f"  {name:<42}{us:>7.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"best": best, "rows": rows, "components_us": dict(steps)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
