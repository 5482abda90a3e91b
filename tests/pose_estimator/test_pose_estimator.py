"""The pose estimator's core on synthetic runs (services/pose_estimator/synthetic.py): straight,
turn on the spot, tilted and bent pipe, wheel slip; the EKF against the truth and against the
paper's three-register average."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from pipescan.inprocess import InProcessPipeline
from services.pose_estimator import synthetic as syn
from services.pose_estimator.config import PoseEstimatorSettings
from services.pose_estimator.core import Core

SEEDS = (0, 1, 2)
# The generator's robot is a free body on a flat or tilted floor, not on a round pipe's curved
# floor: the pipe constraint (tests/pose_estimator/test_in_pipe.py) is off here.
FREE = {"pipe": {"nominal_diameter_mm": None}}


def free_settings(extra: dict | None = None) -> PoseEstimatorSettings:
    data = {**FREE, **(extra or {})}
    return PoseEstimatorSettings.model_validate(data)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class Result:
    def __init__(self, run: syn.PoseRun, settings: PoseEstimatorSettings | None = None,
                 drop_imu: bool = False) -> None:
        self.run = run
        self.core = Core(settings or free_settings())
        self.ekf, self.baseline = [], []
        for stream, msg in run.messages:
            if drop_imu and stream == "raw/imu":
                continue
            for out_stream, pose in self.core.on_message(stream, msg):
                (self.ekf if out_stream == "state/pose" else self.baseline).append(pose)

    def position_error(self, poses) -> np.ndarray:
        return np.linalg.norm(np.array([p.position_m for p in poses]) - self.run.truth_position_m, axis=1)

    def heading_error(self, poses) -> np.ndarray:
        return np.abs(wrap(np.array([p.rpy_rad[2] for p in poses]) - self.run.truth_rpy_rad[:, 2]))

    def angle_error(self, poses, axis: int) -> np.ndarray:
        return np.abs(wrap(np.array([p.rpy_rad[axis] for p in poses]) - self.run.truth_rpy_rad[:, axis]))


def straight(seconds=20.0, v=0.1, **kw) -> syn.Trajectory:
    return syn.Trajectory((syn.Segment(3), syn.Segment(seconds, v), syn.Segment(2)), **kw)


@pytest.fixture(scope="module", params=SEEDS)
def straight_run(request):
    return Result(syn.generate(straight(), seed=request.param))


def test_one_pose_per_encoder_sample_from_each_estimator(straight_run):
    r = straight_run
    n_enc = sum(1 for s, _ in r.run.messages if s == "raw/encoders")
    assert len(r.ekf) == len(r.baseline) == n_enc
    assert [p.stamp_ns for p in r.ekf] == list(r.run.truth_stamp_ns)
    assert {p.estimator for p in r.ekf} == {"ekf"} and {p.estimator for p in r.baseline} == {"three_register"}
    cov = np.array([p.covariance_diag for p in r.ekf])
    assert np.all(cov >= 0) and np.all(np.isfinite(cov))
    # uncertainty along the track grows while driving (odometry integrates), heading too
    assert cov[-1, 0] > cov[60, 0] and cov[-1, 5] > cov[60, 5]


def test_straight_run_errors(straight_run):
    r = straight_run
    ekf_err = r.position_error(r.ekf)
    assert ekf_err.max() < 0.03  # 2 m: the odometry, with pitch error from the accelerometer bias
    assert r.heading_error(r.ekf).max() < 0.01
    assert abs(r.ekf[-1].travelled_m - r.run.truth_travelled_m[-1]) < 0.01
    assert ekf_err[-1] < r.position_error(r.baseline)[-1]
    assert not any(p.slip_detected for p in r.ekf)


def test_standstill_does_not_drift():
    r = Result(syn.generate(syn.Trajectory((syn.Segment(60.0),)), seed=4))
    assert r.position_error(r.ekf).max() < 1e-3
    assert r.heading_error(r.ekf).max() < 2e-3  # the gyro bias is learnt at rest (zero-rate update)
    assert abs(r.ekf[-1].speed_mps) < 1e-3


@pytest.mark.parametrize("seed", SEEDS)
def test_turn_on_the_spot(seed):
    # the board's w = 0.3 rad/s turns the skid-steer robot slower by the effective track factor
    half_turn_s = math.pi * syn.SensorModel().effective_track_factor / 0.3
    traj = syn.Trajectory((syn.Segment(3), syn.Segment(half_turn_s, 0.0, 0.3), syn.Segment(2),
                           syn.Segment(20, 0.1), syn.Segment(2)))
    r = Result(syn.generate(traj, seed=seed))
    assert abs(r.run.truth_rpy_rad[-1, 2]) > 3.0  # it did turn round
    assert r.heading_error(r.ekf).max() < 0.01
    assert r.position_error(r.ekf)[-1] < 0.03
    assert r.position_error(r.ekf)[-1] < r.position_error(r.baseline)[-1]
    # the turn is yaw about the body z: no slip, no position change while turning
    turning = slice(4 * 20, int((3 + half_turn_s) * 20))
    assert np.max(np.linalg.norm(np.array([p.position_m for p in r.ekf[turning]]), axis=1)) < 0.01


@pytest.mark.parametrize("seed", SEEDS)
def test_tilted_and_bent_pipe(seed):
    traj = straight(30.0, pitch_rad=math.radians(-5), roll_rad=math.radians(2),
                    bends=(syn.Bend(1.0, 1.0, math.radians(4)),))
    r = Result(syn.generate(traj, seed=seed))
    assert r.run.truth_position_m[-1, 2] > 0.1  # it climbed
    after_start = slice(2, None)  # the first pose comes before the first IMU sample: level
    assert r.angle_error(r.ekf, 1)[after_start].max() < 0.012  # pitch: accelerometer bias / g
    assert r.angle_error(r.ekf, 0)[after_start].max() < 0.012
    err = r.position_error(r.ekf)
    assert err[-1] < 0.05 and err[-1] < r.position_error(r.baseline)[-1]
    # odometry is projected through the pitch: the climb is there within the pitch error
    assert abs(r.ekf[-1].position_m[2] - r.run.truth_position_m[-1, 2]) < 0.04


SLIP_TRAJ = syn.Trajectory((syn.Segment(3), syn.Segment(40, 0.1), syn.Segment(2)),
                           slips=(syn.SlipEpisode(10, 3, 0.5, 0.5), syn.SlipEpisode(25, 4, 0.4, 0.4)))


@pytest.mark.parametrize("seed", SEEDS)
def test_wheel_slip_is_detected_and_bridged_by_the_imu(seed):
    r = Result(syn.generate(SLIP_TRAJ, seed=seed))
    t = (r.run.truth_stamp_ns - r.run.truth_stamp_ns[0]) * 1e-9
    in_slip = ((t > 10.3) & (t < 12.8)) | ((t > 25.3) & (t < 28.8))
    flags = np.array([p.slip_detected for p in r.ekf])
    far_from_slip = ((t < 9.5) | (t > 14.5)) & ((t < 24.5) | (t > 30.0))
    assert flags[in_slip].mean() > 0.6
    assert flags[far_from_slip].mean() < 0.02
    # odometry alone overshoots by the slipped distance (0.15 + 0.16 m); the EKF keeps most of it out
    enc = [m for s, m in r.run.messages if s == "raw/encoders"]
    wheel_m = 0.0325 * (enc[-1].left_rad + enc[-1].right_rad) / 2
    odometry_excess = wheel_m - r.run.truth_travelled_m[-1]
    assert odometry_excess > 0.25
    ekf_err = r.position_error(r.ekf)[-1]
    assert ekf_err < 0.5 * odometry_excess
    assert ekf_err < 0.5 * r.position_error(r.baseline)[-1]


def test_slip_detection_can_be_switched_off_and_then_odometry_errs():
    """The test above can fail: without slip handling the EKF follows the spinning wheels."""
    run = syn.generate(SLIP_TRAJ, seed=0)
    blind = free_settings({"slip": {"speed_gate_nis": 1e12, "yaw_gate_radps": 1e3}})
    with_slip, without = Result(run), Result(run, blind)
    assert not any(p.slip_detected for p in without.ekf)
    assert without.position_error(without.ekf)[-1] > 2 * with_slip.position_error(with_slip.ekf)[-1]


def test_encoders_only_is_dead_reckoning():
    r = Result(syn.generate(straight(10.0), seed=1), drop_imu=True)
    assert len(r.ekf) > 0 and r.position_error(r.ekf).max() < 0.02


def test_arrival_order_does_not_change_the_output():
    """Through the runtime's stamp merge: the two inputs arriving interleaved at random give the
    poses of the sorted order, bit for bit."""
    run = syn.generate(straight(5.0), seed=2)
    reference = Result(run).ekf
    by_stream = {"raw/encoders": [], "raw/imu": []}
    for s, m in run.messages:
        by_stream[s].append(m)
    rng = random.Random(5)
    feed, i, j = [], 0, 0
    enc, imu = by_stream["raw/encoders"], by_stream["raw/imu"]
    while i < len(enc) or j < len(imu):
        if j >= len(imu) or (i < len(enc) and rng.random() < 0.3):
            feed.append(("raw/encoders", enc[i].model_copy(update={"seq": i})))
            i += 1
        else:
            feed.append(("raw/imu", imu[j].model_copy(update={"seq": j})))
            j += 1
    pipe = InProcessPipeline(["pose_estimator"], settings={"pose_estimator": FREE})
    pipe.feed_all(feed)
    pipe.finish()
    got = pipe.outputs_of("state/pose")
    assert [p.model_copy(update={"seq": 0}) for p in got] == reference


def test_the_wheels_cumulative_heading_holds_the_gyro_bias_between_standstills():
    """A gyro whose bias wanders: between standstills only the wheels' heading can tell."""
    sensors = syn.SensorModel(gyro_bias_walk=1e-4)
    traj = syn.Trajectory((syn.Segment(3), syn.Segment(150, 0.05, 0.002), syn.Segment(2)))
    run = syn.generate(traj, sensors, seed=3)
    with_heading = Result(run)
    without = Result(run, free_settings({"wheels": {"heading_tick_sigma": 0.0}}))
    assert with_heading.heading_error(with_heading.ekf).max() < 0.01
    assert with_heading.heading_error(with_heading.ekf)[-1] < 0.5 * without.heading_error(without.ekf)[-1]


_real_empty = np.empty


def nan_filled_empty(shape, dtype=float, *args, **kwargs):
    """np.empty with every floating buffer full of NaN: what a filter reads from one shows."""
    out = _real_empty(shape, dtype, *args, **kwargs)
    if np.issubdtype(out.dtype, np.floating):
        out.fill(np.nan)
    return out


def test_the_filter_never_reads_uninitialised_memory(monkeypatch):
    """np.empty hands back whatever the allocator held: a filter that read it would differ between
    a live run and its replay. With every fresh buffer full of NaN the poses are unchanged."""
    run = syn.generate(syn.Trajectory((syn.Segment(2), syn.Segment(6, 0.1, 0.05), syn.Segment(2))), seed=3)
    reference = Result(run).ekf
    monkeypatch.setattr(np, "empty", nan_filled_empty)
    poisoned = Result(run).ekf
    assert all(math.isfinite(v) for p in poisoned for v in (*p.position_m, *p.rpy_rad, *p.covariance_diag))
    assert poisoned == reference
