"""The EKF in a pipe, on the simulator's own robot (services/simulator/robot.py: skid steer on the
curved floor, creep, MPU6050 with scale and misalignment errors): a short inspection drive - out,
a 180-degree turn on the spot, back - at the inspection's slow scan speed, with the settings the
demo hands over (services/simulator/scenario.py: service_settings, the calibration, never truth).

A guard for the assembled cloud's accuracy (bench/cloud_accuracy.py): with true poses the cloud
is 0.32 mm off the wall (the TVS), and of the pose's errors the lateral and height position of
base_link and the roll move the rings against the wall (the along-track position and the heading
barely do: re-assembling the default inspection on true poses with one EKF component put back
showed it), so those are held here at bounds that keep the cloud within the paper's 0.5 mm. The
free-body filter (no pipe constraint, as main had it) is 2 mm rms off in height and 4.6 mrad in
roll on this drive, which the test catches."""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from pipescan.config import deep_merge
from services.pose_estimator.config import PoseEstimatorSettings
from services.pose_estimator.core import Core

from .test_pose_estimator import nan_filled_empty

SPEED_MPS = 0.007   # the default inspection's scan speed (eq. 8-10)
LEG_S = 12.0        # 8.4 cm each way: the turnaround is what matters, and the test must be fast
TURN_RADPS = 0.3


@lru_cache(maxsize=1)
def scenario():
    from services.simulator.scenario import Scenario, default_scenario_path

    return Scenario.load(default_scenario_path())


def half_turn_s() -> float:
    """How long the robot takes for half a turn on the spot: the board turns the wheels at
    -+w B/2, and the skid track makes the body turn slower."""
    robot = scenario().robot
    return math.pi * robot.effective_track_width_m / (TURN_RADPS * robot.track_width_m)


def simulated_drive(profile: list[tuple[float, float, float]], seed: int | None = None):
    """The simulator's robot on a drive profile: the estimator's inputs in merge order, the truth
    stamps (sensor time), the truth and the settings the demo hands the pose estimator."""
    from services.simulator.robot import simulate_robot
    from services.simulator.scenario import service_settings

    run = simulate_robot(scenario(), profile, seed=scenario().sim.seed if seed is None else seed)
    enc, imu = run.messages()
    merged = sorted([(m.stamp_ns, 0, i, "raw/encoders", m) for i, m in enumerate(enc)]
                    + [(m.stamp_ns, 1, i, "raw/imu", m) for i, m in enumerate(imu)], key=lambda e: e[:3])
    settings = service_settings(scenario(), "-", "-", "-")["pose_estimator"]
    return [(s, m) for *_, s, m in merged], run.sensor_time_ns(run.truth["t_s"]), run.truth, settings


@lru_cache(maxsize=1)
def drive():
    turn_s = half_turn_s()
    t_out = 3.0 + LEG_S
    t_turn = t_out + 1.5
    t_back = t_turn + turn_s + 1.5
    profile = [(0.0, 0.0, 0.0), (3.0, SPEED_MPS, 0.0), (t_out, 0.0, 0.0), (t_turn, 0.0, -TURN_RADPS),
               (t_turn + turn_s, 0.0, 0.0), (t_back, SPEED_MPS, 0.0), (t_back + LEG_S, 0.0, 0.0),
               (t_back + LEG_S + 1.0, 0.0, 0.0)]
    return (*simulated_drive(profile), t_turn + turn_s)


@lru_cache(maxsize=2)
def errors(free_body: bool = False) -> dict[str, np.ndarray]:
    return estimate({"pipe": {"nominal_diameter_mm": None}} if free_body else None)


def estimate(extra: dict | None = None, share: float = 1.0) -> dict[str, np.ndarray]:
    """EKF minus truth at every encoder sample: lateral and height of base_link (m; CCS1 is the
    pipe frame here: level straight pipe, start on the bottom line along the axis), roll and yaw
    (rad), and whether the sample is after the turn."""
    messages, stamps, truth, settings, turn_end_s = drive()
    messages = messages[:int(round(len(messages) * share))]
    core = Core(PoseEstimatorSettings.model_validate(deep_merge(settings, extra or {})))
    poses = [pose for stream, m in messages for out, pose in core.on_message(stream, m) if out == "state/pose"]
    t = np.array([p.stamp_ns for p in poses], dtype=float)
    true_pos = np.stack([np.interp(t, stamps, truth["position_ccs1"][:, k]) for k in range(3)], axis=1)
    true_rpy = np.unwrap(truth["rpy_ccs1"], axis=0)
    true_rpy = np.stack([np.interp(t, stamps, true_rpy[:, k]) for k in range(3)], axis=1)
    pos = np.array([p.position_m for p in poses])
    rpy = np.array([p.rpy_rad for p in poses])
    yaw = (rpy[:, 2] - true_rpy[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return {"lateral": pos[:, 1] - true_pos[:, 1], "height": pos[:, 2] - true_pos[:, 2],
            "roll": rpy[:, 0] - true_rpy[:, 0], "yaw": yaw,
            "after_turn": (t - stamps[0]) * 1e-9 > turn_end_s + 1.0}


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a ** 2)))


def test_in_pipe_lateral_height_and_roll_stay_within_the_cloud_budget():
    e = errors()
    assert rms(e["lateral"]) < 0.5e-3 and np.abs(e["lateral"]).max() < 1.2e-3
    assert rms(e["height"]) < 0.5e-3 and np.abs(e["height"]).max() < 1.0e-3
    assert rms(e["roll"]) < 1.5e-3


def test_without_the_pipe_constraint_the_same_drive_errs_beyond_the_budget():
    """The test above can fail: the free-body filter on the same data."""
    e = errors(free_body=True)
    assert rms(e["lateral"]) > 0.5e-3 or rms(e["height"]) > 0.5e-3 or rms(e["roll"]) > 1.5e-3


def test_in_pipe_filter_never_reads_uninitialised_memory(monkeypatch):
    """As test_pose_estimator's test of the same name, with the pipe constraint on (on the drive up
    to the middle of the turn, to stay fast)."""
    reference = estimate(share=0.5)
    monkeypatch.setattr(np, "empty", nan_filled_empty)
    poisoned = estimate(share=0.5)
    for key in reference:
        np.testing.assert_array_equal(poisoned[key], reference[key])


def pitch_on_a_drive_after(alignment: bool, seed: int = 2) -> np.ndarray:
    """Pitch error (rad) of the EKF while driving out at the scan speed, after the controller's
    start: at rest, then (alignment) half a turn left, rest, half a turn back right, rest. Seed 2
    of the default scenario draws an IMU whose tilt on the robot reads as a 3.5 mrad pitch."""
    turn_s = half_turn_s()
    hold = 5.0
    profile, t = [(0.0, 0.0, 0.0)], hold
    if alignment:
        profile += [(t, 0.0, TURN_RADPS), (t + turn_s, 0.0, 0.0),
                    (t + turn_s + hold, 0.0, -TURN_RADPS), (t + 2 * turn_s + hold, 0.0, 0.0)]
        t += 2 * (turn_s + hold)
    profile += [(t, SPEED_MPS, 0.0), (t + LEG_S, 0.0, 0.0)]
    messages, stamps, truth, settings = simulated_drive(profile, seed)
    core = Core(PoseEstimatorSettings.model_validate(settings))
    poses = [pose for stream, m in messages for out, pose in core.on_message(stream, m) if out == "state/pose"]
    t_pose = np.array([p.stamp_ns for p in poses], dtype=float)
    driving = (t_pose - stamps[0]) * 1e-9 > t + 1.0
    true_pitch = np.interp(t_pose, stamps, truth["rpy_ccs1"][:, 1])
    return (np.array([p.rpy_rad[1] for p in poses]) - true_pitch)[driving]


def test_the_alignment_turn_tells_the_imu_tilt_from_the_pipe_slope():
    """Facing one way, the IMU's tilt and the pipe's slope both read as pitch, so the robot would
    drive its whole outbound pass with the pitch off (and the height drifting with it); half a
    turn and back at rest separates them (the controller's alignment)."""
    aligned, straight = pitch_on_a_drive_after(True), pitch_on_a_drive_after(False)
    assert rms(aligned) < 0.7e-3
    assert rms(straight) > 2.0e-3
