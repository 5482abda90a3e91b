"""Synthetic raw streams of an inspection, at the robot's rates, for tests and benchmarks.

Not the simulator (services/simulator is the physics stand-in): this produces the raw messages
directly, cheaply and lazily, in stamp order, with plausible values: the robot drives straight
down the axis of a 24 in pipe, the TVS sweeps rings of elevations on the left wall, a dent sits at
a configurable chainage. Angles come from pipescan.geometry (the inverse of the triangulation),
the pulse counts from the angles, so a real assembler can turn them back into points.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from pipescan.geometry import STEP_RAD, angles_of
from schemas import (Battery, Imu, LightSample, Message, RobotStatus, TvsSample, TvsStatus,
                     WheelEncoders)
from schemas.keys import STREAMS

CLOCK_HZ = 150e6      # the TVS board's timer used for pulse counts
WHEEL_RADIUS_M = 0.05
TICKS_PER_RAD = 1000 / (2 * math.pi)
_RANK = {name: i for i, name in enumerate(STREAMS)}
# The procedure these streams follow, recorded with them (a replay takes a recording's settings,
# replay.plan.recorded_settings): the synthetic robot drives straight from the start and never
# turns, so its controller must not wait for the alignment's half turns.
SYNTHETIC_SETTINGS = {"inspection_controller": {"alignment_turn": False}}


@dataclass(frozen=True)
class SyntheticInspection:
    duration_s: float = 10.0
    tvs_hz: float = 45.0
    points_per_ring: int = 45
    encoder_hz: float = 20.0
    imu_hz: float = 50.0
    status_hz: float = 10.0
    speed_mps: float = 0.02
    pipe_radius_m: float = 0.3048
    dent_chainage_m: float = 0.05
    dent_length_m: float = 0.03
    dent_depth_m: float = 0.004
    dent_every_m: float = 0.0  # repeat the dent along the pipe (0: one dent)
    sa_rpm: float = 6000.0
    k: int = 2
    seed: int = 1
    start_ns: int = 1_000_000_000
    idle_s: float = 0.25  # the TVS board reports idle (homed) this long before scanning scan 1

    # -- one stream each ----------------------------------------------------------------------
    def _times(self, hz: float) -> Iterator[tuple[int, int]]:
        period = int(round(1e9 / hz))
        end = self.start_ns + int(self.duration_s * 1e9)
        i, t = 0, self.start_ns
        while t <= end:
            yield i, t
            i += 1
            t = self.start_ns + i * period

    def _x_at(self, t_ns: int) -> float:
        return self.speed_mps * (t_ns - self.start_ns) / 1e9

    def _tvs(self) -> Iterator[tuple[str, Message]]:
        n = self.points_per_ring
        gammas = np.radians(np.linspace(-60.0, 60.0, n))
        rng = np.random.default_rng(self.seed)
        base_m = 0.20
        period_counts = CLOCK_HZ * 60.0 / self.sa_rpm
        ring_points: list | None = None
        for i, t in self._times(self.tvs_hz):
            ring, idx = divmod(i, n)
            if idx == 0 or ring_points is None:
                ring_points = self._ring_angles(ring, gammas, rng, base_m, period_counts)
            alpha, beta, g, stop_counts, light_counts = (v[idx] for v in ring_points)
            device_t = (t // 1000) % (1 << 32)
            yield "raw/tvs", TvsSample(
                stamp_ns=t, seq=i, device_t_us=device_t, scan_id=1, ring_id=ring, point_index=idx,
                valid=True, ring_end=idx == n - 1, alpha_steps=int(round(alpha / STEP_RAD)),
                gamma_steps=int(round(g / STEP_RAD)), alpha_rad=float(alpha), gamma_rad=float(g),
                beta_rad=float(beta), beta_step_rad=2 * math.pi / period_counts, k_requested=self.k,
                k_valid=self.k, period_counts_sum=int(round(period_counts)) * self.k,
                stop_counts_sum=int(stop_counts), sa_rpm=self.sa_rpm, duration_ns=int(self.k * 60e9 / self.sa_rpm))
            yield "raw/light", LightSample(
                stamp_ns=t, seq=i, device_t_us=device_t, scan_id=1, ring_id=ring, point_index=idx,
                amplitude_counts=int(light_counts), amplitude=int(light_counts) / 4095)

    def _ring_angles(self, ring: int, gammas: np.ndarray, rng: np.random.Generator, base_m: float,
                     period_counts: float) -> tuple[np.ndarray, ...]:
        """Angles, counts and light of one ring's points, vectorised (the robot moves little in a ring)."""
        n = len(gammas)
        t_first = self.start_ns + int(ring * n * 1e9 / self.tvs_hz)
        x_robot = self._x_at(t_first)
        radius = np.full(n, self.pipe_radius_m)
        offset = x_robot - self.dent_chainage_m
        if self.dent_every_m > 0:
            offset = (offset + self.dent_every_m / 2) % self.dent_every_m - self.dent_every_m / 2
        in_dent = (abs(offset) < self.dent_length_m / 2) & (np.abs(gammas) < 0.35)
        radius[in_dent] -= self.dent_depth_m
        # spots on the left wall, in the TVS frame (origin on the pipe axis, for simplicity)
        wall = np.column_stack([np.full(n, base_m / 2), radius * np.cos(gammas), radius * np.sin(gammas)])
        wall += rng.normal(0.0, 0.0003, (n, 3))
        alpha, beta, g = angles_of(wall, base_m)
        stop_counts = np.round(beta / (2 * math.pi) * period_counts).astype(np.int64) * self.k
        light_counts = rng.integers(30, 60, n)
        return alpha, beta, g, stop_counts, light_counts

    def _encoders(self) -> Iterator[tuple[str, Message]]:
        for i, t in self._times(self.encoder_hz):
            wheel_rad = self._x_at(t) / WHEEL_RADIUS_M
            ticks = int(wheel_rad * TICKS_PER_RAD)
            yield "raw/encoders", WheelEncoders(
                stamp_ns=t, seq=i, device_t_us=(t // 1000) % (1 << 32), left_ticks=ticks, right_ticks=ticks,
                left_rad=ticks / TICKS_PER_RAD, right_rad=ticks / TICKS_PER_RAD, applied_v_mps=self.speed_mps,
                applied_w_radps=0.0, pwm_left=0.3, pwm_right=0.3)

    def _imu(self) -> Iterator[tuple[str, Message]]:
        rng = np.random.default_rng(self.seed + 1)
        for i, t in self._times(self.imu_hz):
            a = rng.normal(0.0, 0.02, 3)
            w = rng.normal(0.0, 0.001, 3)
            yield "raw/imu", Imu(
                stamp_ns=t, seq=i, device_t_us=(t // 1000) % (1 << 32),
                accel_mps2=(float(a[0]), float(a[1]), 9.81 + float(a[2])),
                gyro_radps=(float(w[0]), float(w[1]), float(w[2])), temperature_c=24.5,
                accel_range_g=2, gyro_range_dps=250)

    def _status(self) -> Iterator[tuple[str, Message]]:
        for i, t in self._times(self.status_hz):
            device_t = (t // 1000) % (1 << 32)
            elapsed = (t - self.start_ns) / 1e9
            soc = max(0.0, 1.0 - elapsed / 36000.0)
            yield "raw/battery", Battery(stamp_ns=t, seq=i, device_t_us=device_t,
                                         voltage_v=11.1 + 1.5 * soc, state_of_charge=soc)
            # homed and idle at first, so the controller's homing completes and its first pass
            # starts scan 1, the scan every sample carries: otherwise no ring ever gets its cmd/scan
            # and the assembler holds them all
            scanning = elapsed >= self.idle_s
            yield "raw/tvs_status", TvsStatus(
                stamp_ns=t, seq=i, device_t_us=device_t, state="scanning" if scanning else "idle",
                scan_id=1 if scanning else 0,
                ring_id=int(elapsed * self.tvs_hz) // self.points_per_ring, homed=True,
                sa_rpm_target=self.sa_rpm, sa_rpm_measured=self.sa_rpm, alpha_steps=1280, gamma_steps=0,
                rx_frames=i, rx_rejected=0, missed_stop_pulses=0, double_stop_pulses=0)
            yield "raw/robot_status", RobotStatus(
                stamp_ns=t, seq=i, device_t_us=device_t, state="driving", motors_enabled=True,
                watchdog_trips=0, rx_frames=i, rx_rejected=0)

    def messages(self) -> Iterator[tuple[str, Message]]:
        """Every raw message of the inspection, by (stamp, stream rank, seq)."""
        streams = [self._tvs(), self._encoders(), self._imu(), self._status()]
        iters = [(((m.stamp_ns, _RANK[s], m.seq), s, m) for s, m in g) for g in streams]
        for _, stream, message in heapq.merge(*iters, key=lambda item: item[0]):
            yield stream, message

    @property
    def rate_per_s(self) -> float:
        return 2 * self.tvs_hz + self.encoder_hz + self.imu_hz + 3 * self.status_hz


def write_recording(path, inspection: SyntheticInspection, robot: str = "pig-01", **writer_options) -> int:
    """Record the inspection's raw streams as the archiver would; returns the message count."""
    from schemas import encode_json
    from services.archiver.writer import RecordingInfo, RecordingWriter

    info = RecordingInfo(robot=robot, recorder="synthetic", scenario=f"synthetic {inspection!r}",
                         pipe_nominal_diameter_mm=2000 * inspection.pipe_radius_m,
                         run_config={"settings": SYNTHETIC_SETTINGS})
    n = 0
    with RecordingWriter(path, info, **writer_options) as writer:
        for stream, message in inspection.messages():
            writer.add(stream, encode_json(message))
            n += 1
    return n
