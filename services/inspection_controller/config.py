"""Settings of the inspection controller: scan pattern, speed bound inputs (eq. 8-10), procedure."""
from __future__ import annotations

from pydantic import Field, model_validator

from pipescan.config import ServiceConfig, Settings


class ScanPattern(Settings):
    """A SCAN_CMD pattern in degrees; the bridge converts to stepper steps."""

    alpha_deg: tuple[float, ...] = Field((90.0,), min_length=1, max_length=64,
                                         description="laser horizontal angle of each ring of a cycle")
    gamma_start_deg: float = -40.0
    gamma_step_deg: float = Field(2.0, gt=0)
    gamma_count: int = Field(61, ge=1, le=1024)


class RescanSettings(Settings):
    """The second, denser scan of a marked zone."""

    enabled: bool = True
    gamma_step_deg: float = Field(0.5, gt=0, description="finer than the pass pattern")
    alpha_offsets_deg: tuple[float, ...] = Field((-1.5, 0.0, 1.5), min_length=1,
                                                 description="several rings a cycle, close together along the pipe")
    orientation_margin_deg: float = Field(10.0, ge=0)
    chainage_margin_m: float = Field(0.03, ge=0)
    speed_factor: float = Field(0.5, gt=0, le=1, description="of the pass speed")
    max_zones: int = Field(8, ge=0)
    merge_gap_m: float = Field(0.05, ge=0, description="zones of one half closer than this along the pipe are rescanned as one")


class InspectionControllerSettings(Settings):
    tick_ms: int = Field(100, ge=10, le=1000, description="command period, sensor time")
    motion_timeout_ms: int = Field(500, ge=50, le=5000, description="drive board watchdog")
    state_every_ticks: int = Field(10, ge=1, description="inspection/state rate")

    # TVS timing: the inputs of eq. 8-10
    clock_hz: float = Field(1_000_000.0, gt=0, description="F_T")
    sa_rpm: float = Field(12_000.0, gt=0, le=17_000)
    k: int = Field(3, ge=1, le=32)
    processing_s: float = Field(0.007, ge=0, description="p_t")
    scan_distance_m: float | None = Field(
        None, gt=0, description="d_m of eq. 8-10; default: the shortest SA-to-wall distance over the pass "
                                "pattern, from the nominal pipe, the TVS height and base")
    base_m: float = Field(0.20, gt=0, description="TVS base a (LP to SA), for d_m")
    speed_safety: float = Field(0.9, gt=0, le=1)
    max_ring_pitch_mm: float = Field(10.0, gt=0, description="axial spacing of rings a pass must keep: Table 1's "
                                                               "smallest ring-wide feature, a 10 mm weld")
    max_speed_mps: float = Field(0.05, gt=0, le=0.5)
    spinup_tolerance: float = Field(0.02, gt=0, lt=1)
    spinup_timeout_s: float = Field(10.0, gt=0, description="sensor time for the TVS to start a scan before it is skipped")

    pattern: ScanPattern = ScanPattern()
    rescan: RescanSettings = RescanSettings()

    # geometry the controller needs to aim rescans (nominal, from the blueprint and the robot)
    nominal_diameter_mm: float = Field(609.6, gt=0)
    tvs_height_above_axis_m: float = Field(-0.12, description="negative: the TVS rides below the axis")
    start_chainage_m: float = Field(0.0, description="chainage of the CCS1 origin")

    # the procedure
    max_travel_m: float = Field(2.0, gt=0, description="outbound length when the battery allows more")
    turnaround_soc: float = Field(0.66, gt=0, lt=1, description="B_l1: end the outbound pass at this charge")
    abort_soc: float = Field(0.15, ge=0, lt=1, description="stop everything below this charge")
    return_stop_x_m: float = Field(0.05, description="end the return pass here, CCS1 x")
    turn_rate_radps: float = Field(0.3, gt=0, le=3)
    alignment_turn: bool = Field(
        True, description="before the outbound pass, turn half a turn on the spot and back, standing still after "
                          "each: the pose estimator then tells the pipe's slope from the accelerometer's offset "
                          "(both read as pitch while the robot faces one way)")
    alignment_hold_s: float = Field(
        5.0, ge=0, description="standing still before and after each alignment half turn: the gyro's biases "
                               "are learnt at rest, and a bias error turns into a heading error while turning")
    turn_tolerance_rad: float = Field(0.02, gt=0)
    turn_timeout_s: float = Field(
        60.0, gt=0, description="sensor time a turn on the spot may take before the inspection is aborted (a half "
                                "turn takes ~11 s at 0.3 rad/s)")
    heading_gain: float = Field(1.0, ge=0, description="yaw-rate command per radian of heading error")
    position_tolerance_m: float = Field(0.005, gt=0)
    transit_speed_mps: float = Field(0.03, gt=0, le=0.5, description="driving to a rescan zone, not scanning")
    hold_after_pass_s: float = Field(1.5, ge=0, description="hold still after a pass so the scan's end arrives")
    wait_for_verdicts: bool = Field(True, description="block at pass ends for the classifier's verdict")

    @model_validator(mode="after")
    def _check(self) -> "InspectionControllerSettings":
        if self.abort_soc >= self.turnaround_soc:
            raise ValueError("abort_soc must be below turnaround_soc")
        return self


class Config(ServiceConfig[InspectionControllerSettings]):
    settings: InspectionControllerSettings = InspectionControllerSettings()
    barrier_timeout_s: float = Field(60.0, gt=0, description="wall time without a word from the classifier (its per-ring rescan messages) while waiting for a verdict, before going on without it")
