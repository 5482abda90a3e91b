"""`pipescan status`: what is alive on both sides of the link, with rates and lag, from the bus.

Listens for `--listen-s` seconds on the liveliness tokens (`pipescan/<robot>/alive/*`) and the
health streams (`pipescan/<robot>/health/*`) through the local router, which sees the robot's
services across the link as well as the base station's. Rates are the change of a service's
message counters between its two most recent health messages over the change of its uptime
(one health only: the average since start, marked `~`); lag is the health's `lag_ns`, how far the
newest stamp received is ahead of the newest stamp processed.
"""
from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

from pipescan.bus import Bus, BusConfig
from pipescan.config import read_mapping
from pipescan.errors import RejectedMessage
from pipescan.graph import load_graph
from schemas import Health, decode
from schemas.keys import DEFAULT_ROBOT, HEALTH_PREFIX


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="list the live services of both sides with rates and lag")
    p.add_argument("--config", metavar="FILE", help="YAML with robot and bus (any service's site config)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="router to ask (overrides --config)")
    p.add_argument("--robot", help="robot name (overrides --config)")
    p.add_argument("--listen-s", type=float, default=2.5, help="how long to collect health messages")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--json-out", metavar="FILE", help="also write the JSON here")
    p.set_defaults(func=run)


def service_of(name: str) -> str:
    """The graph service a health or liveliness name belongs to (`archiver.robot`: `archiver`)."""
    return name.partition(".")[0]


def side_of(name: str) -> str:
    """Where a service runs: its side in the graph; an instance named after a side
    (`archiver.robot`, `archiver.base`) runs there; '?' for names the graph does not know."""
    service, _, instance = name.partition(".")
    if instance in ("robot", "base"):
        return instance
    spec = load_graph().services.get(service)
    return spec.side if spec is not None else "?"


def seen_alive(rows: list[dict], service: str) -> bool:
    """A graph service is up if it, or any instance of it, is alive."""
    return any(r["alive"] and service_of(r["service"]) == service for r in rows)


class StatusCollector:
    def __init__(self) -> None:
        self.alive: dict[str, bool] = {}
        self.health: dict[str, list[Health]] = {}
        self.lock = threading.Lock()

    def on_alive(self, service: str, alive: bool) -> None:
        with self.lock:
            self.alive[service] = alive

    def on_health(self, key: str, payload: bytes) -> None:
        try:
            h = decode(payload, Health)
        except RejectedMessage:
            return
        with self.lock:
            hist = self.health.setdefault(h.service, [])
            hist.append(h)
            del hist[:-2]

    def rows(self) -> list[dict]:
        with self.lock:
            names = sorted(set(self.alive) | set(self.health), key=lambda n: (side_of(n), n))
            rows = []
            for name in names:
                hist = self.health.get(name, [])
                last = hist[-1] if hist else None
                row = {"service": name, "side": side_of(name),
                       "alive": self.alive.get(name, False), "state": last.state if last else None,
                       "uptime_s": last.uptime_s if last else None, "in_per_s": None, "out_per_s": None,
                       "rate_kind": None, "lag_ms": round(last.lag_ns / 1e6, 1) if last else None,
                       "rejected": sum(last.rejected.values()) if last else None,
                       "queue_depth": last.queue_depth if last else None}
                if len(hist) == 2 and hist[1].uptime_s > hist[0].uptime_s:
                    dt = hist[1].uptime_s - hist[0].uptime_s
                    row["in_per_s"] = round((sum(hist[1].messages_in.values()) - sum(hist[0].messages_in.values())) / dt, 1)
                    row["out_per_s"] = round((sum(hist[1].messages_out.values()) - sum(hist[0].messages_out.values())) / dt, 1)
                    row["rate_kind"] = "recent"
                elif last is not None and last.uptime_s > 0:
                    row["in_per_s"] = round(sum(last.messages_in.values()) / last.uptime_s, 1)
                    row["out_per_s"] = round(sum(last.messages_out.values()) / last.uptime_s, 1)
                    row["rate_kind"] = "average"
                rows.append(row)
        return rows


def table(rows: list[dict], expected: dict[str, str]) -> str:
    head = ["service", "side", "alive", "state", "uptime_s", "in/s", "out/s", "lag_ms", "rejected", "queue"]
    lines = [" | ".join(head), " | ".join("-" * len(h) for h in head)]
    seen = set()
    for r in rows:
        seen.add(service_of(r["service"]))
        mark = "~" if r["rate_kind"] == "average" else ""
        cells = [r["service"], r["side"], "yes" if r["alive"] else "NO", r["state"] or "-",
                 "-" if r["uptime_s"] is None else f"{r['uptime_s']:.0f}",
                 "-" if r["in_per_s"] is None else f"{mark}{r['in_per_s']}",
                 "-" if r["out_per_s"] is None else f"{mark}{r['out_per_s']}",
                 "-" if r["lag_ms"] is None else str(r["lag_ms"]),
                 "-" if r["rejected"] is None else str(r["rejected"]),
                 "-" if r["queue_depth"] is None else str(r["queue_depth"])]
        lines.append(" | ".join(cells))
    for name, side in expected.items():
        if name not in seen:
            lines.append(" | ".join([name, side, "NO", "not seen", "-", "-", "-", "-", "-", "-"]))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    data = read_mapping(args.config) if args.config else {}
    robot = args.robot or str(data.get("robot", DEFAULT_ROBOT))
    bus_config = BusConfig.model_validate(data.get("bus", {}))
    bus_config.store_forward = type(bus_config.store_forward)()  # status watches, it needs no recovery
    if args.connect:
        bus_config.connect = args.connect
        bus_config.mode = "client"
    bus_config = BusConfig.from_env(bus_config)
    collector = StatusCollector()
    with Bus(bus_config, robot) as bus:
        bus.subscribe_raw(f"pipescan/{robot}/{HEALTH_PREFIX}/*", collector.on_health)
        bus.watch_alive(collector.on_alive)  # history=True: tokens already present are reported
        time.sleep(args.listen_s)
    rows = collector.rows()
    expected = {n: s.side for n, s in load_graph().services.items()}
    result = {"robot": robot, "listened_s": args.listen_s, "services": rows,
              "missing": sorted(n for n in expected if not seen_alive(rows, n))}
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2) if args.json else table(rows, expected))
    return 0
