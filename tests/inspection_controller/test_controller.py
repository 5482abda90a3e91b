"""The inspection controller's core driven directly, against a small kinematic plant that obeys
its commands D later (as the simulator does in lockstep)."""
from __future__ import annotations

import math

import pytest

from pipescan.geometry import allowed_speed_mps
from pipescan.runtime import make_core
from schemas import (Battery, MotionCommand, Pose, RescanRequests, RescanZone, RobotStatus, ScanCommand,
                     TvsStatus)
from pipescan.runtime import StampMerger

MS = 1_000_000
D_NS = 300 * MS


class Plant:
    """Robot + TVS board stand-in: applies commands at stamp + D, reports at the boards' rates."""

    def __init__(self, soc_per_m: float = 0.05, refuse_scans: bool = False):
        self.refuse_scans = refuse_scans
        self.t = 0
        self.x = 0.0
        self.yaw = 0.0
        self.travelled = 0.0
        self.soc = 1.0
        self.soc_per_m = soc_per_m
        self.v = 0.0
        self.w = 0.0
        self.pending: list[tuple[int, object]] = []
        self.tvs_state = "idle"
        self.homed = False
        self.rpm = 0.0
        self.scan_id = 0
        self.home_done_at = None

    def command(self, msg):
        self.pending.append((msg.stamp_ns + D_NS, msg))

    def _apply_due(self):
        due = [p for p in self.pending if p[0] <= self.t]
        self.pending = [p for p in self.pending if p[0] > self.t]
        for _, msg in due:
            if isinstance(msg, MotionCommand):
                self.v, self.w = msg.v_mps, msg.w_radps
            elif isinstance(msg, ScanCommand):
                if msg.action == "home":
                    self.tvs_state = "homing"
                    self.home_done_at = self.t + 500 * MS
                elif msg.action == "start" and self.refuse_scans:
                    pass  # the board refuses it (out of its limits): stays idle
                elif msg.action == "start":
                    self.tvs_state, self.scan_id, self.rpm = "scanning", msg.scan_id, msg.sa_rpm
                elif msg.action == "stop":
                    self.tvs_state, self.rpm = "idle", 0.0

    def step(self, dt_ns):
        """Advance and return the messages the boards (and the pose estimator) would publish."""
        out = []
        end = self.t + dt_ns
        while self.t < end:
            self.t += 10 * MS
            self._apply_due()
            if self.home_done_at is not None and self.t >= self.home_done_at:
                self.tvs_state, self.homed, self.home_done_at = "idle", True, None
            dt = 0.01
            self.yaw += self.w * dt
            self.x += self.v * math.cos(self.yaw) * dt
            self.travelled += self.v * dt
            self.soc -= abs(self.v * dt) * self.soc_per_m + 1e-6
            if self.t % (50 * MS) == 0:
                out.append(("state/pose", Pose(stamp_ns=self.t, estimator="ekf", position_m=(self.x, 0.0, 0.0),
                                               rpy_rad=(0.0, 0.0, self.yaw), speed_mps=self.v, yaw_rate_radps=self.w,
                                               travelled_m=self.travelled, covariance_diag=(0,) * 6)))
            if self.t % (100 * MS) == 0:
                out.append(("raw/battery", Battery(stamp_ns=self.t, device_t_us=0, voltage_v=12.0,
                                                   state_of_charge=max(0.0, self.soc))))
                out.append(("raw/tvs_status", TvsStatus(
                    stamp_ns=self.t, device_t_us=0, state=self.tvs_state, scan_id=self.scan_id, ring_id=0,
                    homed=self.homed, sa_rpm_target=self.rpm, sa_rpm_measured=self.rpm, alpha_steps=0,
                    gamma_steps=0, rx_frames=0, rx_rejected=0, missed_stop_pulses=0, double_stop_pulses=0)))
                out.append(("raw/robot_status", RobotStatus(stamp_ns=self.t, device_t_us=0, state="driving",
                                                            motors_enabled=True, watchdog_trips=0, rx_frames=0,
                                                            rx_rejected=0)))
        return out


ORDERED = ["state/pose", "raw/battery", "raw/tvs_status", "raw/robot_status"]


def run(settings=None, verdict_delay_ticks=0, zones_by_pass=None, max_s=2000, verdicts=True, plant=None):
    """Lockstep loop: the plant never runs past the newest motion command + D."""
    core = make_core("inspection_controller", settings or {"max_travel_m": 0.3, "return_stop_x_m": 0.02})
    merger = StampMerger(ORDERED)
    plant = plant or Plant()
    seqs: dict[str, int] = {}
    outputs = []
    last_cmd = 0
    pending_verdicts: list[list] = []   # [ticks_left, RescanRequests]
    scans_seen: dict[int, ScanCommand] = {}
    passes_announced = set()
    while plant.t < max_s * 1000 * MS:
        horizon = last_cmd + D_NS
        if plant.t >= horizon:
            # nothing new can be simulated: deliver a pending verdict (the classifier catching up)
            if not pending_verdicts:
                break
            for pv in pending_verdicts:
                pv[0] = 0
        else:
            for stream, msg in plant.step(horizon - plant.t if horizon - plant.t < 100 * MS else 100 * MS):
                seq = seqs.get(stream, 0)
                seqs[stream] = seq + 1
                for s, m in merger.push(stream, msg.model_copy(update={"seq": seq})):
                    outputs += list(core.on_message(s, m))
        for pv in list(pending_verdicts):
            pv[0] -= 1
            if pv[0] <= 0:
                pending_verdicts.remove(pv)
                outputs += list(core.on_message("analysis/rescan", pv[1]))
        for stream, msg in outputs:
            if stream in ("cmd/motion", "cmd/scan"):
                plant.command(msg)
            if stream == "cmd/motion":
                last_cmd = max(last_cmd, msg.stamp_ns)
            if stream == "cmd/scan":
                scans_seen[msg.scan_id] = msg
                if msg.action == "stop" and verdicts and msg.pass_index not in passes_announced:
                    passes_announced.add(msg.pass_index)
                    zones = (zones_by_pass or {}).get(msg.pass_index, [])
                    pending_verdicts.append([verdict_delay_ticks, RescanRequests(
                        stamp_ns=msg.stamp_ns, ring_id=0, pass_index=msg.pass_index, pass_end=True, zones=zones)])
        yield from outputs
        outputs = []
        if core.finished:
            break


def collect(**kw):
    return list(run(**kw))


def test_whole_procedure_reaches_done():
    out = collect()
    states = [m for s, m in out if s == "inspection/state"]
    phases = [m.phase for m in states]
    for phase in ("homing", "outbound", "turnaround", "return", "done"):
        assert phase in phases
    assert phases.index("outbound") < phases.index("turnaround") < phases.index("return") < phases.index("done")
    scans = [m for s, m in out if s == "cmd/scan"]
    assert [m.action for m in scans] == ["home", "start", "stop", "start", "stop"]
    assert scans[1].side == "left" and scans[1].pass_kind == "outbound"
    assert scans[3].side == "right" and scans[3].pass_kind == "return"


def test_one_motion_command_per_tick_and_barrier_counts():
    out = collect()
    motion = [m for s, m in out if s == "cmd/motion"]
    stamps = [m.stamp_ns for m in motion]
    assert all(b - a == 100 * MS for a, b in zip(stamps, stamps[1:]))
    scans_so_far = 0
    for s, m in out:
        if s == "cmd/scan":
            scans_so_far += 1
        elif s == "cmd/motion":
            assert m.scan_commands_issued == scans_so_far


def test_speed_obeys_eq_8_to_10():
    core = make_core("inspection_controller", {})
    s = core.settings
    bound = allowed_speed_mps(core.scan_distance_m, s.clock_hz, s.sa_rpm, s.k, s.processing_s)
    out = collect()
    scanning_v = [abs(m.v_mps) for s, m in out if s == "cmd/motion" and m.v_mps]
    assert scanning_v and max(scanning_v) <= bound * s.speed_safety + 1e-9
    loose = {"max_ring_pitch_mm": 1000.0}
    slow, fast = make_core("inspection_controller", loose), make_core("inspection_controller", dict(loose, sa_rpm=17000.0))
    assert fast.pass_speed_mps > slow.pass_speed_mps  # eq. 8-10: a faster SA allows a faster robot
    assert slow.pass_speed_mps == pytest.approx(slow.eq10_speed_mps)


def test_the_ring_pitch_bounds_the_speed_too():
    from pipescan.geometry import point_time_s
    core = make_core("inspection_controller", {"max_ring_pitch_mm": 5.0})
    s = core.settings
    cycle_s = point_time_s(s.k, s.sa_rpm, s.processing_s) * s.pattern.gamma_count * len(s.pattern.alpha_deg)
    assert core.pass_speed_mps == pytest.approx(0.005 / cycle_s)
    assert core.pass_speed_mps < core.eq10_speed_mps


def test_commands_do_not_depend_on_when_the_verdict_arrives():
    zones = {0: [RescanZone(zone_id="z1", chainage_from_m=0.15, chainage_to_m=0.2, orientation_from_deg=250,
                            orientation_to_deg=290, side="left", reason="test")]}
    early = [(s, m) for s, m in collect(zones_by_pass=zones, verdict_delay_ticks=0)]
    late = [(s, m) for s, m in collect(zones_by_pass=zones, verdict_delay_ticks=40)]
    assert [(s, m.model_dump()) for s, m in early] == [(s, m.model_dump()) for s, m in late]


def test_blocks_at_pass_end_until_the_verdict():
    gen = run(settings={"max_travel_m": 0.2}, verdicts=False, max_s=400)
    out = list(gen)
    phases = [m.phase for s, m in out if s == "inspection/state"]
    assert "turnaround" not in phases  # no verdict: it never turns


def test_rescan_zone_gets_a_dense_restricted_scan_with_a_turn_for_the_other_half():
    zones = {0: [RescanZone(zone_id="z1", chainage_from_m=0.15, chainage_to_m=0.2, orientation_from_deg=250,
                            orientation_to_deg=290, side="left", reason="corrosion depth uncertain")]}
    out = collect(zones_by_pass=zones)
    scans = [m for s, m in out if s == "cmd/scan" and m.action == "start"]
    assert [m.pass_kind for m in scans] == ["outbound", "return", "rescan"]
    rescan = scans[-1]
    assert rescan.side == "left" and rescan.pass_index == 2
    assert rescan.gamma_step_deg < scans[0].gamma_step_deg
    span = rescan.gamma_step_deg * (rescan.gamma_count - 1)
    assert span < scans[0].gamma_step_deg * (scans[0].gamma_count - 1)
    assert rescan.alpha_count == 3
    phases = [m.phase for s, m in out if s == "inspection/state"]
    last_turn = len(phases) - 1 - phases[::-1].index("turnaround")
    assert phases.index("return") < last_turn  # turned back to face the left half
    final = [m for s, m in out if s == "inspection/state"][-1]
    assert final.phase == "done" and final.rescans_done == 1 and final.rescans_pending == 0


def test_low_battery_aborts_and_stops():
    out = collect(settings={"max_travel_m": 50.0, "turnaround_soc": 0.97, "abort_soc": 0.96})
    final = [m for s, m in out if s == "inspection/state"][-1]
    assert final.phase == "aborted"
    assert [m for s, m in out if s == "cmd/motion"][-1].v_mps == 0.0


def test_bad_settings_are_refused():
    from pipescan.errors import ConfigError
    with pytest.raises(ConfigError, match="abort_soc"):
        make_core("inspection_controller", {"abort_soc": 0.8, "turnaround_soc": 0.5})


def test_a_scan_the_board_does_not_take_up_aborts_the_inspection():
    out = collect(plant=Plant(refuse_scans=True))
    final = [m for s, m in out if s == "inspection/state"][-1]
    assert final.phase == "aborted" and "not started by the TVS board" in final.note
    assert [m for s, m in out if s == "cmd/motion"][-1].v_mps == 0.0


def test_rescan_pattern_stays_inside_the_pass_field_of_view():
    core = make_core("inspection_controller", {})
    p = core.settings.pattern
    lo, hi = p.gamma_start_deg, p.gamma_start_deg + p.gamma_step_deg * (p.gamma_count - 1)
    for zone_range, side in [((0.0, 359.0), "left"), ((250.0, 290.0), "left"), ((60.0, 120.0), "right"),
                             ((60.0, 120.0), "left"), ((350.0, 10.0), "right")]:
        z = RescanZone(zone_id="z", chainage_from_m=1.0, chainage_to_m=1.1, orientation_from_deg=zone_range[0],
                       orientation_to_deg=zone_range[1], side=side, reason="t")
        pat = core.zone_pattern(z)
        g1 = pat.gamma_start_deg + pat.gamma_step_deg * (pat.gamma_count - 1)
        assert lo - 1e-9 <= pat.gamma_start_deg < g1 <= hi + 1e-9, (zone_range, side, pat)
    narrow = core.zone_pattern(RescanZone(zone_id="z", chainage_from_m=1.0, chainage_to_m=1.1,
                                          orientation_from_deg=265.0, orientation_to_deg=275.0, side="left",
                                          reason="t"))
    assert narrow.gamma_count * narrow.gamma_step_deg < 0.5 * (hi - lo)


def test_overlapping_zones_of_one_half_are_rescanned_once():
    from services.inspection_controller.core import merge_zones

    def zone(zid, c0, c1, o0, o1, side="right"):
        return RescanZone(zone_id=zid, chainage_from_m=c0, chainage_to_m=c1, orientation_from_deg=o0,
                          orientation_to_deg=o1, side=side, reason=zid)

    zones = [zone("a", 1.70, 1.80, 10, 100), zone("b", 1.77, 1.87, 120, 150), zone("c", 1.90, 1.95, 30, 40),
             zone("d", 1.85, 1.95, 0, 359.9, side="left"), zone("e", 0.84, 0.94, 0, 359.9), zone("f", 0.84, 0.94, 0, 359.9)]
    merged = merge_zones(zones, gap_m=0.05)
    assert [(z.side, z.chainage_from_m, z.chainage_to_m) for z in merged] == [
        ("right", 0.84, 0.94), ("right", 1.70, 1.95), ("left", 1.85, 1.95)]
    right = merged[1]
    assert (right.orientation_from_deg, right.orientation_to_deg) == (10.0, 150.0)
    assert merged[0].orientation_to_deg == 359.9 and merged[0].zone_id == "e+f"
    wrap = merge_zones([zone("g", 1.0, 1.1, 350, 10), zone("h", 1.05, 1.2, 5, 20)], 0.05)[0]
    assert (wrap.orientation_from_deg, wrap.orientation_to_deg) == (350.0, 20.0)


def test_d_m_is_the_nearest_wall_spot_of_the_pattern():
    from services.inspection_controller.core import shortest_scan_distance_m
    core = make_core("inspection_controller", {})
    s = core.settings
    # centred TVS, alpha 90: every spot is r across, a along the base
    centred = core.settings.model_copy(update={"tvs_height_above_axis_m": 0.0})
    assert shortest_scan_distance_m(centred) == pytest.approx(math.hypot(0.3048, s.base_m))
    # below the axis, the lowest elevation of the pattern sees the nearest wall
    assert core.scan_distance_m < math.hypot(0.3048, s.base_m)
    assert make_core("inspection_controller", {"scan_distance_m": 0.25}).scan_distance_m == 0.25


def _before_the_outbound_scan(out):
    motion = []
    for s, m in out:
        if s == "cmd/scan" and m.action == "start":
            break
        if s == "cmd/motion":
            motion.append(m)
    return motion


def test_alignment_half_turn_left_and_back_right_at_rest_before_the_outbound_pass():
    settings = {"max_travel_m": 0.3, "return_stop_x_m": 0.02}
    out = collect(settings=settings)
    s = make_core("inspection_controller", settings).settings
    hold_ticks = round(s.alignment_hold_s * 1000 / s.tick_ms)
    w = [m.w_radps for m in _before_the_outbound_scan(out)]
    assert all(m.v_mps == 0.0 for m in _before_the_outbound_scan(out))  # on the spot
    turning = [i for i, x in enumerate(w) if x != 0.0]
    left = [i for i in turning if w[i] > 0]
    right = [i for i in turning if w[i] < 0]
    assert left and right and max(left) < min(right)          # left first, then back the other way
    dt = s.tick_ms / 1000.0
    assert sum(w[i] for i in left) * dt == pytest.approx(math.pi, abs=0.1)
    assert sum(w[i] for i in right) * dt == pytest.approx(-math.pi, abs=0.1)
    # at rest before the first half turn, between the two and after the second
    assert min(left) >= hold_ticks
    assert min(right) - max(left) > hold_ticks
    assert len(w) - max(right) > hold_ticks
    states = [m for s_, m in out if s_ == "inspection/state"]
    phases = [m.phase for m in states]
    assert phases.index("homing") < phases.index("aligning") < phases.index("outbound")
    assert any("alignment" in m.note for m in states if m.phase == "aligning")


def test_without_the_alignment_the_robot_does_not_turn_before_the_outbound_pass():
    out = collect(settings={"max_travel_m": 0.3, "return_stop_x_m": 0.02, "alignment_turn": False})
    assert all(m.w_radps == 0.0 and m.v_mps == 0.0 for m in _before_the_outbound_scan(out))
    assert "aligning" not in [m.phase for s, m in out if s == "inspection/state"]


class StuckPlant(Plant):
    """A robot whose wheels do not turn it (wedged): it obeys speed, never yaw rate."""

    def _apply_due(self):
        super()._apply_due()
        self.w = 0.0


def test_a_robot_that_cannot_turn_aborts_the_inspection_instead_of_spinning_forever():
    out = collect(plant=StuckPlant(), max_s=400)
    states = [m for s, m in out if s == "inspection/state"]
    assert states[-1].phase == "aborted"
    assert any("not done in 60 s" in m.note for m in states)
    assert not any(m.action == "start" for s, m in out if s == "cmd/scan")  # never got to scan
    assert [m for s, m in out if s == "cmd/motion"][-1].w_radps == 0.0


def test_rests_last_at_least_their_seconds_and_not_a_tick_more():
    # 0.3 s of 100 ms ticks is 3 ticks (0.3 * 1000 / 100 is 3.0000000000000004 in floats);
    # 0.25 s needs 3 (2 would cut the rest short); the pass-end hold and the alignment rests agree
    core = make_core("inspection_controller", {"tick_ms": 100, "hold_after_pass_s": 0.3, "alignment_hold_s": 0.25})
    assert [core.ticks_for(t) for t in (0.0, 0.1, 0.25, 0.3, 0.7, 5.0)] == [0, 1, 3, 3, 7, 50]
    assert core.hold_ticks == 3
    assert [t.settle for t in core.tasks if getattr(t, "phase", "") == "aligning"] == [3, 3, 3]
