"""The scan procedure of the paper's Figure 8 and section 4.4, as a deterministic state machine.

The controller ticks on sensor time: every `tick_ms` of stamps it emits one MotionCommand (which
also feeds the drive board's watchdog and, on the simulator, the lockstep), plus ScanCommands and
InspectionState when they change. A tick T is decided once every ordered input up to T has been
seen (the runtime's merge guarantees the order), from the state as of T.

Rescan requests arrive asynchronously (the classifier lags the robot by many rings). They are only
used at a pass end: the robot holds still for `hold_after_pass_s` so that the scan's last samples
arrive, then the controller stops ticking (the simulator pauses in lockstep) until the verdict for
that pass is in; ordered messages that arrive meanwhile are held and replayed afterwards. The
commands therefore depend on the data only, never on timing.

Procedure: home the LP, align (at rest, half a turn on the spot to the left, at rest, back to the
right, at rest: the pose estimator tells the pipe's slope from the IMU's tilt, which read alike
while the robot faces one way), outbound pass scanning the pipe's left half at the eq. 8-10 speed until
B_l1 or the planned length, turn on the spot, return pass scanning the right half, then one denser
scan of every zone the classifier marked (turning when the zone is on the half the TVS does not
face), then done.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable

from pipescan.geometry import allowed_speed_mps, point_time_s
from pipescan.runtime import Emit, ServiceCore
from schemas import (Battery, InspectionState, Message, MotionCommand, Pose, RescanRequests, RescanZone,
                     RobotStatus, ScanCommand, TvsStatus)
from schemas.cloud import PassKind, Side
from schemas.inspection import Phase

from .config import InspectionControllerSettings, ScanPattern


def _toward_zero(value: float) -> float:
    """Micro-units, rounded towards zero so that a rounded speed never exceeds its bound."""
    return math.trunc(value * 1e6) / 1e6


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class RobotView:
    """What the controller knows at a tick, from its ordered inputs."""

    x_m: float = 0.0
    yaw_rad: float = 0.0
    travelled_m: float = 0.0
    soc: float = 1.0
    tvs: TvsStatus | None = None
    robot: RobotStatus | None = None
    has_pose: bool = False


class Block(Exception):
    """Raised by a task that cannot decide its tick before an async input arrives."""


@dataclass
class TickOut:
    v_mps: float = 0.0
    w_radps: float = 0.0
    scans: list[ScanCommand] = field(default_factory=list)
    note: str = ""


class Task:
    phase: Phase = "init"
    done: bool = False

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        raise NotImplementedError


class HomeTask(Task):
    phase: Phase = "homing"

    def __init__(self) -> None:
        self.sent = False

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        if not self.sent:
            out.scans.append(ctl.scan_command(t_ns, action="home", scan_id=0))
            self.sent = True
            return
        tvs = ctl.view.tvs
        if tvs is not None and tvs.homed and tvs.state == "idle" and tvs.stamp_ns > ctl.home_sent_ns:
            self.done = True


class ScanPassTask(Task):
    """Drive over [start, end] of CCS1 x scanning; then hold, and wait for the verdict if asked."""

    def __init__(self, phase: Phase, pass_index: int, kind: PassKind, side: Side, pattern: ScanPattern,
                 end_x_m: float, target_yaw: float, speed_factor: float, wait_verdict: bool,
                 stop_on_soc: float | None) -> None:
        self.phase = phase
        self.pass_index = pass_index
        self.kind = kind
        self.side = side
        self.pattern = pattern
        self.end_x_m = end_x_m
        self.target_yaw = target_yaw
        self.speed_factor = speed_factor
        self.wait_verdict = wait_verdict
        self.stop_on_soc = stop_on_soc
        self.step = "start"
        self.scan_id = 0
        self.hold_left = 0
        self.started_ns = 0
        self.failed = False

    def _direction(self, ctl: "Core") -> float:
        """+1 to move towards +x. The TVS keeps facing the robot's left whichever way it drives."""
        return 1.0 if self.end_x_m >= ctl.view.x_m else -1.0

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        view = ctl.view
        if self.step == "start":
            self.started_ns = t_ns
            self.scan_id = ctl.next_scan_id()
            self.direction = self._direction(ctl)
            out.scans.append(ctl.scan_command(t_ns, action="start", scan_id=self.scan_id, pass_index=self.pass_index,
                                              kind=self.kind, side=self.side, pattern=self.pattern))
            self.step = "spinup"
            return
        if self.step == "spinup":
            tvs = view.tvs
            target = ctl.settings.sa_rpm
            if (tvs is not None and tvs.state == "scanning" and tvs.scan_id == self.scan_id
                    and abs(tvs.sa_rpm_measured - target) <= ctl.settings.spinup_tolerance * target):
                self.step = "drive"
            elif t_ns - self.started_ns > ctl.settings.spinup_timeout_s * 1e9:
                # the board did not take the scan up (refused, or the SA will not spin): go on
                out.note = f"scan {self.scan_id} ({self.kind}) not started by the TVS board"
                ctl.failed_scans += 1
                self.failed = True
                self.done = True
                if self.kind != "rescan":
                    ctl.abort_reason = out.note  # no pass, no inspection
                return
            else:
                return
        if self.step == "drive":
            remaining = (self.end_x_m - view.x_m) * self.direction
            low_battery = self.stop_on_soc is not None and view.soc <= self.stop_on_soc
            if remaining <= 0.0 or low_battery:
                out.scans.append(ctl.scan_command(t_ns, action="stop", scan_id=self.scan_id,
                                                  pass_index=self.pass_index, kind=self.kind, side=self.side))
                out.note = "battery B_l1 reached" if low_battery else "planned length reached"
                self.step = "hold"
                self.hold_left = ctl.hold_ticks
                return
            speed = ctl.pass_speed_mps * self.speed_factor
            out.v_mps = self.direction * ctl.heading_sign(self.target_yaw) * speed
            out.w_radps = ctl.heading_hold(self.target_yaw)
            return
        if self.step == "hold":
            if self.hold_left > 0:
                self.hold_left -= 1
                return
            self.step = "verdict" if self.wait_verdict else "finished"
        if self.step == "verdict":
            if self.pass_index not in ctl.verdict_complete:
                raise Block(f"waiting for the classifier's verdict on pass {self.pass_index}")
            self.step = "finished"
        self.done = True


class TurnTask(Task):
    """Turn on the spot to a heading, then stand still for `settle` ticks. `sense` (+1 left, -1
    right) fixes which way a half turn goes, where the heading error alone (about +-pi) would
    leave it to the estimate's noise."""

    def __init__(self, target_yaw: float, sense: float | None = None, settle_ticks: int = 3,
                 note: str = "", phase: Phase = "turnaround") -> None:
        self.phase = phase
        self.target_yaw = target_yaw
        self.sense = sense
        self.settle = settle_ticks
        self.note = note
        self.started_ns: int | None = None

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        if self.note:
            out.note, self.note = self.note, ""  # announced once, on the task's first tick
        if self.started_ns is None:
            self.started_ns = t_ns
        err = wrap_angle(self.target_yaw - ctl.view.yaw_rad)
        if self.sense is not None and abs(err) > math.pi / 2 and err * self.sense < 0:
            err += math.copysign(2.0 * math.pi, self.sense)
        if abs(err) > ctl.settings.turn_tolerance_rad:
            if (t_ns - self.started_ns) * 1e-9 > ctl.settings.turn_timeout_s:
                # a robot that cannot turn (wedged, a wheel stalled): end the inspection rather
                # than spin the wheels until the battery is flat
                ctl.abort_reason = (f"turn to {math.degrees(self.target_yaw):.0f} deg not done in "
                                    f"{ctl.settings.turn_timeout_s:g} s (heading {math.degrees(ctl.view.yaw_rad):.1f} deg)")
                self.done = True
                return
            rate = min(ctl.settings.turn_rate_radps, max(0.05, abs(err)))
            out.w_radps = math.copysign(rate, err)
            return
        self.sense = None  # arrived: from here only the small error counts
        if self.settle > 0:
            self.settle -= 1
            return
        self.done = True


class TransitTask(Task):
    """Drive, not scanning, to a CCS1 x (forward or in reverse) keeping the heading."""

    phase: Phase = "rescan"

    def __init__(self, target_x_m: float, target_yaw: float) -> None:
        self.target_x_m = target_x_m
        self.target_yaw = target_yaw

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        err = self.target_x_m - ctl.view.x_m
        if abs(err) <= ctl.settings.position_tolerance_m:
            self.done = True
            return
        speed = min(ctl.settings.transit_speed_mps, max(0.005, abs(err)))
        out.v_mps = math.copysign(speed, err) * ctl.heading_sign(self.target_yaw)
        out.w_radps = ctl.heading_hold(self.target_yaw)


class PlanRescansTask(Task):
    """At the end of the return pass: turn the verdicts of both passes into rescan tasks."""

    phase: Phase = "rescan"

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        ctl.plan_rescans()
        self.done = True


class DoneTask(Task):
    phase: Phase = "done"

    def tick(self, ctl: "Core", t_ns: int, out: TickOut) -> None:
        self.done = True


def shortest_scan_distance_m(s: InspectionControllerSettings) -> float:
    """d_m for eq. 8-10: the nearest wall spot of the pass pattern, seen from the SA. The laser
    leaves the LP (a ahead of the SA) at elevation gamma in the plane across the pipe (alpha 90
    deg); the TVS sits `tvs_height_above_axis_m` off the axis of the nominal circle."""
    r = s.nominal_diameter_mm / 2000.0
    h = -s.tvs_height_above_axis_m  # the axis, seen from the TVS
    p = s.pattern
    gammas = [math.radians(p.gamma_start_deg + p.gamma_step_deg * i) for i in range(p.gamma_count)]
    best = math.inf
    for g in gammas:
        sin_g = math.sin(g)
        disc = (h * sin_g) ** 2 - h * h + r * r
        if disc < 0:
            continue
        t = h * sin_g + math.sqrt(disc)   # along the ray from the LP to the wall
        best = min(best, math.hypot(t, s.base_m))
    return best if math.isfinite(best) else r


def merge_zones(zones: list[RescanZone], gap_m: float) -> list[RescanZone]:
    """One rescan for zones of the same half that overlap along the pipe (or nearly): the union of
    their chainages and of their clock ranges; a ring-wide zone stays ring-wide. Deterministic:
    zones are taken in chainage order, ties by id."""
    merged: list[RescanZone] = []
    for side in ("left", "right"):
        group = sorted((z for z in zones if z.side == side), key=lambda z: (z.chainage_from_m, z.zone_id))
        current: list[RescanZone] = []
        for z in group + [None]:  # type: ignore[list-item]
            if z is not None and current and z.chainage_from_m <= max(c.chainage_to_m for c in current) + gap_m:
                current.append(z)
                continue
            if current:
                merged.append(_union(current))
            current = [z] if z is not None else []
    return sorted(merged, key=lambda z: (z.chainage_from_m, z.side))


def _union(zones: list[RescanZone]) -> RescanZone:
    if len(zones) == 1:
        return zones[0]
    spans = [((z.orientation_to_deg - z.orientation_from_deg) % 360.0, z) for z in zones]
    if any(span >= 350.0 or span == 0.0 for span, _ in spans):
        lo, hi = 0.0, 359.9
    else:
        # the smallest arc holding every zone's arc: start at the zone that leaves the least out
        best = None
        for _, z0 in spans:
            start = z0.orientation_from_deg
            end = max(((z.orientation_from_deg - start) % 360.0) + span for span, z in spans)
            if best is None or end < best[1]:
                best = (start, end)
        lo, hi = best[0], (best[0] + min(best[1], 359.9)) % 360.0
    return RescanZone(zone_id="+".join(z.zone_id for z in zones), side=zones[0].side,
                      chainage_from_m=min(z.chainage_from_m for z in zones),
                      chainage_to_m=max(z.chainage_to_m for z in zones),
                      orientation_from_deg=round(lo, 6), orientation_to_deg=round(hi, 6),
                      reason="; ".join(sorted({z.reason for z in zones})))


class Core(ServiceCore):
    settings: InspectionControllerSettings

    def ticks_for(self, seconds: float) -> int:
        """Control ticks that last at least `seconds` (a rest is never cut short), not one more
        for a float's rounding (0.3 s of 100 ms ticks is 3, not 4)."""
        return max(0, math.ceil(seconds * 1000 / self.settings.tick_ms - 1e-9))

    def __init__(self, settings: InspectionControllerSettings) -> None:
        super().__init__(settings)
        s = settings
        self.tick_ns = s.tick_ms * 1_000_000
        self.hold_ticks = self.ticks_for(s.hold_after_pass_s)
        self.view = RobotView()
        self.next_tick_ns: int | None = None
        self.tick_count = 0
        self.scan_commands_issued = 0
        self._scan_id = 0
        self.home_sent_ns = -1
        self.zones: dict[int, list[RescanZone]] = {}
        self.verdict_complete: set[int] = set()
        self.held: list[tuple[str, Message]] = []
        self.blocked_reason = ""
        self.finished = False
        self.rescans_total = 0
        self.rescans_done = 0
        self.failed_scans = 0
        self.abort_reason = ""
        self.phase: Phase = "init"
        self.last_v = 0.0
        self.scan_distance_m = s.scan_distance_m or shortest_scan_distance_m(s)
        # eq. 8-10 bounds the motion during one point; the ring pitch bounds it over a cycle of rings
        self.eq10_speed_mps = s.speed_safety * allowed_speed_mps(self.scan_distance_m, s.clock_hz, s.sa_rpm, s.k,
                                                                 s.processing_s)
        cycle_s = point_time_s(s.k, s.sa_rpm, s.processing_s) * s.pattern.gamma_count * len(s.pattern.alpha_deg)
        self.pitch_speed_mps = s.max_ring_pitch_mm / 1000.0 / cycle_s
        self.pass_speed_mps = min(s.max_speed_mps, self.eq10_speed_mps, self.pitch_speed_mps)
        self.tasks: list[Task] = [HomeTask()]
        if s.alignment_turn:
            # Two-position alignment: facing one way, the pipe's slope and the IMU's tilt on the
            # robot (and the accelerometer's x offset) all read as pitch; half a turn reverses the
            # slope and not the others. Back the other way, so that the gyro's scale error cancels
            # in the heading. At rest first, so that the gyro's biases are known while turning.
            settle = self.ticks_for(s.alignment_hold_s)
            note = "alignment: half a turn and back (the pipe's slope against the IMU's tilt)"
            self.tasks += [TurnTask(0.0, settle_ticks=settle, note=note, phase="aligning"),
                           TurnTask(math.pi, sense=1.0, settle_ticks=settle, phase="aligning"),
                           TurnTask(0.0, sense=-1.0, settle_ticks=settle, phase="aligning")]
        self.tasks += [
            ScanPassTask("outbound", 0, "outbound", "left", s.pattern, s.max_travel_m, 0.0, 1.0,
                         s.wait_for_verdicts, s.turnaround_soc),
            TurnTask(math.pi),
            ScanPassTask("return", 1, "return", "right", s.pattern, s.return_stop_x_m, math.pi, 1.0,
                         s.wait_for_verdicts, s.abort_soc),
            PlanRescansTask(),
            DoneTask(),
        ]

    # -- helpers used by tasks -------------------------------------------------------------------
    def next_scan_id(self) -> int:
        self._scan_id += 1
        return self._scan_id

    def scan_command(self, t_ns: int, action: str, scan_id: int, pass_index: int = 0,
                     kind: PassKind = "outbound", side: Side = "left",
                     pattern: ScanPattern | None = None) -> ScanCommand:
        s = self.settings
        fields: dict = dict(stamp_ns=t_ns, scan_id=scan_id, action=action, pass_index=pass_index, pass_kind=kind,
                            side=side, sa_rpm=s.sa_rpm, k=s.k)
        if pattern is not None:
            alphas = pattern.alpha_deg
            step = alphas[1] - alphas[0] if len(alphas) > 1 else 0.0
            fields.update(alpha_start_deg=alphas[0], alpha_step_deg=step, alpha_count=len(alphas),
                          gamma_start_deg=pattern.gamma_start_deg, gamma_step_deg=pattern.gamma_step_deg,
                          gamma_count=pattern.gamma_count)
        if action == "home":
            self.home_sent_ns = t_ns
        return ScanCommand(**fields)

    def heading_sign(self, target_yaw: float) -> float:
        """+1 if driving forward at target_yaw moves towards +x in CCS1, else -1."""
        return 1.0 if math.cos(target_yaw) >= 0 else -1.0

    def heading_hold(self, target_yaw: float) -> float:
        err = wrap_angle(target_yaw - self.view.yaw_rad)
        return max(-0.2, min(0.2, self.settings.heading_gain * err))

    def zone_pattern(self, zone: RescanZone) -> ScanPattern:
        """Denser pattern over the zone's clock range: elevations of the zone seen from the TVS."""
        s = self.settings
        r = s.nominal_diameter_mm / 2000.0
        h = s.tvs_height_above_axis_m
        lo, hi = zone.orientation_from_deg, zone.orientation_to_deg
        span = (hi - lo) % 360.0 or 360.0
        # the zone's wall points the TVS can see from this side (lateral > 0), as laser elevations
        thetas = [math.radians(lo + span * f / 16.0) for f in range(17)]
        elevations = []
        for th in thetas:
            y = -r * math.sin(th)          # pipe frame, left positive
            z = r * math.cos(th)
            lateral = y if zone.side == "left" else -y
            if lateral > 1e-3:
                elevations.append(math.degrees(math.atan2(z - h, lateral)))
        p = s.pattern
        fov_lo = p.gamma_start_deg
        fov_hi = p.gamma_start_deg + p.gamma_step_deg * (p.gamma_count - 1)
        if elevations:
            g0 = max(fov_lo, min(elevations) - s.rescan.orientation_margin_deg)
            g1 = min(fov_hi, max(elevations) + s.rescan.orientation_margin_deg)
        if not elevations or g1 <= g0:
            g0, g1 = fov_lo, fov_hi  # a ring-wide zone, or one the pattern cannot aim at: all of the side
        step = s.rescan.gamma_step_deg
        count = max(2, min(1024, int(math.floor((g1 - g0) / step)) + 1))
        alphas = tuple(s.pattern.alpha_deg[0] + off for off in s.rescan.alpha_offsets_deg)
        return ScanPattern(alpha_deg=alphas, gamma_start_deg=g0, gamma_step_deg=step, gamma_count=count)

    def plan_rescans(self) -> None:
        s = self.settings
        if not s.rescan.enabled:
            return
        zones = [z for p in sorted(self.zones) for z in self.zones[p]]
        unique = merge_zones(zones, s.rescan.merge_gap_m)[: s.rescan.max_zones]
        self.rescans_total = len(unique)
        # The robot ends the return pass heading -x, so the TVS faces the right half: do those zones
        # first (reversing towards +x), turn once, then the left ones (reversing towards -x).
        right = sorted((z for z in unique if z.side == "right"), key=lambda z: z.chainage_from_m)
        left = sorted((z for z in unique if z.side == "left"), key=lambda z: -z.chainage_to_m)
        plan: list[Task] = []
        pass_index = 2
        m = s.rescan.chainage_margin_m
        yaw = math.pi
        for group, target_yaw, increasing in ((right, math.pi, True), (left, 0.0, False)):
            if not group:
                continue
            if target_yaw != yaw:
                plan.append(TurnTask(target_yaw))
                yaw = target_yaw
            side: Side = "right" if target_yaw == math.pi else "left"
            for z in group:
                x0 = z.chainage_from_m - s.start_chainage_m
                x1 = z.chainage_to_m - s.start_chainage_m
                start, end = (x0 - m, x1 + m) if increasing else (x1 + m, x0 - m)
                plan.append(TransitTask(start, target_yaw))
                plan.append(ScanPassTask("rescan", pass_index, "rescan", side, self.zone_pattern(z), end, target_yaw,
                                         s.rescan.speed_factor, False, s.abort_soc))
                pass_index += 1
        # insert after the current task (PlanRescansTask) and before DoneTask
        self.tasks[1:1] = plan

    # -- the tick ---------------------------------------------------------------------------------
    def _tick(self, t_ns: int) -> list[Emit]:
        out = TickOut()
        if self.phase not in ("done", "aborted") and (self.view.soc <= self.settings.abort_soc or self.abort_reason):
            self.tasks = [DoneTask()]
            self.phase = "aborted"
            out.note = self.abort_reason or f"battery at {self.view.soc:.2f}, aborting"
        while self.tasks:
            task = self.tasks[0]
            self.phase = task.phase if self.phase != "aborted" else "aborted"
            task.tick(self, t_ns, out)  # may raise Block before anything is emitted for this tick
            if not task.done:
                break
            self.tasks.pop(0)
            if isinstance(task, ScanPassTask) and task.kind == "rescan" and not task.failed:
                self.rescans_done += 1
            if out.scans or out.v_mps or out.w_radps:
                break  # a finishing task that commanded something gets this tick to itself
        emits: list[Emit] = []
        for scan in out.scans:
            self.scan_commands_issued += 1
            emits.append(("cmd/scan", scan))
        finished_now = not self.tasks
        emits.append(("cmd/motion", MotionCommand(
            stamp_ns=t_ns, v_mps=_toward_zero(out.v_mps), w_radps=_toward_zero(out.w_radps),
            timeout_ms=self.settings.motion_timeout_ms, scan_commands_issued=self.scan_commands_issued)))
        self.last_v = out.v_mps
        if finished_now and self.phase != "aborted":
            self.phase = "done"
        if self.tick_count % self.settings.state_every_ticks == 0 or out.scans or out.note or finished_now:
            emits.append(("inspection/state", self._state(t_ns, out.note)))
        self.tick_count += 1
        if finished_now:
            self.finished = True
        return emits

    def _state(self, t_ns: int, note: str) -> InspectionState:
        pending = self.rescans_total - self.rescans_done
        return InspectionState(
            stamp_ns=t_ns, phase=self.phase, pass_index=self._current_pass(), travelled_m=round(self.view.travelled_m, 6),
            position_x_m=round(self.view.x_m, 6), battery_soc=min(1.0, max(0.0, self.view.soc)),
            allowed_speed_mps=round(self.pass_speed_mps, 9), commanded_v_mps=round(self.last_v, 6),
            rescans_pending=max(0, pending), rescans_done=self.rescans_done, note=note)

    def _current_pass(self) -> int:
        for task in self.tasks:
            if isinstance(task, ScanPassTask):
                return task.pass_index
        return 0

    def _apply(self, stream: str, message: Message) -> None:
        v = self.view
        if isinstance(message, Pose):
            v.x_m = message.position_m[0]
            v.yaw_rad = message.rpy_rad[2]
            v.travelled_m = message.travelled_m
            v.has_pose = True
        elif isinstance(message, Battery):
            v.soc = message.state_of_charge
        elif isinstance(message, TvsStatus):
            v.tvs = message
        elif isinstance(message, RobotStatus):
            v.robot = message

    def _ordered(self, stream: str, message: Message) -> list[Emit]:
        emits: list[Emit] = []
        if self.finished:
            return emits
        if self.blocked_reason:
            self.held.append((stream, message))
            return emits
        if self.next_tick_ns is None:
            self.next_tick_ns = (message.stamp_ns // self.tick_ns) * self.tick_ns
        while not self.finished and self.next_tick_ns < message.stamp_ns:
            try:
                emits += self._tick(self.next_tick_ns)
            except Block as block:
                self.blocked_reason = str(block)
                self.held.append((stream, message))
                return emits
            self.next_tick_ns += self.tick_ns
        self._apply(stream, message)
        return emits

    def _resume(self) -> list[Emit]:
        self.blocked_reason = ""
        held, self.held = self.held, []
        emits: list[Emit] = []
        for stream, message in held:
            emits += self._ordered(stream, message)
        return emits

    def on_message(self, stream: str, message: Message) -> Iterable[Emit]:
        if isinstance(message, RescanRequests):
            if message.zones:
                self.zones.setdefault(message.pass_index, []).extend(message.zones)
            if message.pass_end:
                self.verdict_complete.add(message.pass_index)
                if self.blocked_reason:
                    return self._resume()
            return ()
        return self._ordered(stream, message)

    def give_up_waiting(self, reason: str) -> list[Emit]:
        """The shell calls this when a verdict does not come in `barrier_timeout_s` of wall time:
        the inspection goes on without that pass's rescans (and says so)."""
        if not self.blocked_reason:
            return []
        for task in self.tasks:
            if isinstance(task, ScanPassTask) and task.step == "verdict":
                self.verdict_complete.add(task.pass_index)
                break
        return self._resume()
