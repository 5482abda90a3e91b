"""Extended Kalman filter of the robot's 3D pose in a pipe: IMU-driven, corrected by the wheels.

Why an EKF and this state. The robot is non-holonomic (it moves along its body x only), so one
forward speed v plus the attitude gives the whole velocity: the state is

    x = [p (3, CCS1), roll, pitch, yaw (ZYX), v, gyro bias (3), accel bias x, y,
         wheel heading offset]                                                          (13)

- Prediction at the IMU rate: attitude from the bias-corrected gyro (Euler-rate kinematics, fine
  away from pitch +-90 deg, which a pipe robot never reaches); v from the accelerometer's forward
  specific force with gravity removed through the pitch, v' = f_x - b_ax + g sin(pitch); the
  position moves along the body x axis, p' = v R(rpy) e_x, so odometry is projected through pitch
  and yaw.
- Updates at the encoder rate: the wheels' forward speed measures v; the wheels' cumulative
  heading psi_w = r (phi_r - phi_l) / B_eff measures yaw - offset, the offset being a state that
  stays put while the wheels roll straight and wanders with the angle turned (the skid steer's
  effective track is uncertain) and with slip (then it is free). Cumulative, because tick
  quantisation does not accumulate in it: over a straight leg it holds the gyro z bias far
  better than per-interval yaw rates could. The wheels' yaw rate over one interval detects slip
  against the gyro's; gravity in the
  accelerometer's y axis (centripetal v w_z removed) measures roll. At a standstill (both wheels
  still and the set-point zero) a zero-velocity update, a zero-rate update of all three gyro
  biases and a gravity update of the x and y axes (pitch, roll) pin down what drifts. The z axis
  is never used: it is second order in the tilt and its own bias would read as one.
- Slip: a wheel speed whose innovation is beyond the gate (normalised innovation squared), or a
  wheel yaw rate that disagrees with the gyro, raises `slip`; the wheel speed's variance is then
  inflated (the IMU carries v through the episode, with the accelerometer bias the filter learnt
  while the wheels were trusted) and the wheel yaw update is skipped. The wheel corrections of
  the last `onset_lookback_s` before the detection (the ramp into the slip, still under the gate)
  are taken back out of v. A slip ends when the wheels agree again within the release bound. The flag holds for `hold_s`
  after the last disagreement, and gives up after `max_s` (the wheels are then trusted again).
- Commanded speed x time: the board's speed loop holds the wheels at the set-point, so under slip
  the command carries the same error as the wheels; it enters as the standstill condition only.

In a pipe (settings.pipe, the default): the robot rides the floor of a round pipe of known
nominal diameter, which the free-body model above cannot know. The state grows by the pipe's
axis in CCS1 (yaw, slope, and its lateral offset from the start, i.e. where the bottom line is)
and the creep coefficient, and three pseudo-measurements hold at every encoder sample:

    (body z) . axis = 0                      the wheels stand on the floor: the body's z axis is
                                             perpendicular to the pipe axis (pitch = slope);
    tilt around the axis = angle position    the z axis is the floor's normal where base_link is:
                                             its roll on the curved floor is its lateral position;
    |base_link - axis| = rho_b(heading)      base_link (the middle of the wheel footprint) stays at
                                             the distance from the axis that the footprint (track,
                                             wheelbase) sets on a floor of radius R.

Sideways, base_link moves by rho_b / R of what the wheels move on the floor (a rotation about
the axis), and gravity makes the robot creep back to the bottom at creep x sin(angle); both are
in the prediction, the creep coefficient a state. With them the accelerometer's tilt (its own
offset learnt at the start, where the robot rests on the bottom line) is the lateral position,
the lateral drift is the heading relative to the axis (v sin(heading)), and after a turn that
drift finds the gyro's scale-factor error, which no standstill shows. The slope and the
accelerometer's x offset (and the IMU's tilt on the robot) cannot be told apart while the robot
faces one way; a half turn separates them (the slope reverses, the offsets do not): the
controller's alignment before the outbound pass, and the turnaround. The z gyro's scale factor and its tilt
on the die (the x and y gyros see a share of every turn) are states in either mode.

What no on-board sensor can see: a constant slip ratio (the wheels always 2 % faster than the
ground) looks like a smaller wheel; an accelerometer bias along x is indistinguishable from a
pitch until the robot turns (the alignment turn of the scan procedure separates them).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from pipescan.geometry import rpy_matrices

from .config import PoseEstimatorSettings

N = 20
POS, ROLL, PITCH, YAW, V = slice(0, 3), 3, 4, 5, 6
BG = slice(7, 10)
BAX, BAY = 10, 11
WHO = 12  # yaw minus the wheels' cumulative heading: constant while the wheels neither skid nor slip
# z gyro scale error; the IMU's tilt on base_link (its z axis' x and y components): the x and y
# gyros see that share of every turn, the x and y accelerometers that share of gravity
SGZ, MGX, MGY = 13, 14, 15
YA, PA, AY, KC = 16, 17, 18, 19  # pipe axis yaw and slope in CCS1, axis lateral offset, creep
RATE_COLUMNS = [7, 8, 9, SGZ, MGX, MGY]
PIPE_COLUMNS = [0, 1, 2, ROLL, PITCH, YAW, YA, PA, AY]  # what the pipe constraint depends on
FD_STEP = 1e-7
NS = 1e-9


def wrap_pi(angle: float) -> float:
    return float(math.pi - (math.pi - angle) % (2.0 * math.pi))


class PoseEkf:
    def __init__(self, settings: PoseEstimatorSettings) -> None:
        self.s = settings
        self.g = settings.gravity_mps2
        self.x = np.zeros(N)
        self.P = np.zeros((N, N))
        self.t_ns: int | None = None
        self.initialised = False
        self._tilt_from_gravity = False
        self.gyro = np.zeros(3)          # held IMU sample (calibration removed), zero-order hold
        self.accel = np.array([0.0, 0.0, self.g])
        self.travelled_m = 0.0
        self.yaw_rate = 0.0
        self.slip = False
        self._slip_since: int | None = None
        self._slip_last: int | None = None
        self._prev_enc: tuple[int, float, float] | None = None
        self._still_since: int | None = None
        self._v_zero_since: int | None = None
        self._spot_turn = False
        self._heading_anchored = False
        self._turn_accum = 0.0
        self.tick_rad = 2.0 * math.pi / 1440.0  # learnt from the messages (rad / ticks)
        self.last_imu_ns: int | None = None
        self._moved = False
        self._wheel_yaw_rate = 0.0
        self._recent_dv: deque[tuple[int, float]] = deque(maxlen=16)
        self._reset_accumulators()
        self.counters = {"slip_samples": 0, "slip_episodes": 0, "slip_timeouts": 0, "zupt": 0,
                         "long_gaps": 0, "resets": 0, "wheels_only": 0}
        self._gyro_cal = np.array(settings.imu.gyro_bias_calibration)
        self._accel_cal = np.array(settings.imu.accel_bias_calibration)
        self._I = np.eye(N)
        pipe, geo = settings.pipe, settings.geometry
        self.pipe = pipe.nominal_diameter_mm is not None
        self.floor_radius_m = (pipe.nominal_diameter_mm or 0.0) / 2000.0
        self._half_track_sq = (geo.track_width_m / 2.0) ** 2
        self._half_base_sq = (geo.wheelbase_m / 2.0) ** 2
        if self.pipe and self.floor_radius_m ** 2 <= self._half_track_sq + self._half_base_sq:
            raise ValueError(f"pipe.nominal_diameter_mm {pipe.nominal_diameter_mm}: the robot's wheels "
                             f"(track {geo.track_width_m} m, wheelbase {geo.wheelbase_m} m) do not fit")
        self.rho0 = (float(self._footprint_rho(math.cos(math.radians(pipe.start_heading_deg)) ** 2))
                     if self.pipe else 0.0)
        # the sideways part of the motion, scaled by rho_b / R (rotation about the axis); the
        # direction and the factor are refreshed at every encoder sample
        self._lateral_dir = np.array([0.0, 1.0, 0.0])
        self._lateral_shrink = 0.0
        self._creep_rate = np.zeros(3)   # body rates of the creep (expected at a standstill)
        self._cov_dt = 0.0               # time the covariance has not been carried over yet
        imu = settings.imu
        self._q = np.zeros(N)            # process noise densities (diagonal)
        self._q[0:3] = 1e-8
        self._q[ROLL:YAW + 1] = imu.gyro_noise_density ** 2
        self._q[7:10] = imu.gyro_bias_walk ** 2
        self._q[BAX] = self._q[BAY] = imu.accel_bias_walk ** 2
        self._diag = np.diag_indices(N)

    # -- initialisation -------------------------------------------------------------------------
    def initialise(self, t_ns: int, accel: np.ndarray | None) -> None:
        """CCS1: the origin here, z up, x the initial heading (yaw 0). Roll and pitch from gravity
        when an accelerometer sample is at hand, else level with a wide variance."""
        imu = self.s.imu
        x = np.zeros(N)
        P = np.zeros((N, N))
        self._tilt_from_gravity = accel is not None
        if accel is not None:
            fx, fy, fz = accel
            x[ROLL] = math.atan2(fy, fz)
            x[PITCH] = math.atan2(-fx, math.hypot(fy, fz))
            tilt_var = (imu.accel_bias_sigma / self.g) ** 2
            # Roll/pitch from gravity absorb the accelerometer bias: their errors are correlated.
            P[PITCH, BAX] = P[BAX, PITCH] = imu.accel_bias_sigma ** 2 / self.g
            P[ROLL, BAY] = P[BAY, ROLL] = -imu.accel_bias_sigma ** 2 / self.g
            # ... and the IMU's tilt on the robot, which reads as gravity on the x and y axes
            P[PITCH, MGX] = P[MGX, PITCH] = imu.gyro_misalignment_sigma_rad ** 2
            P[ROLL, MGY] = P[MGY, ROLL] = -imu.gyro_misalignment_sigma_rad ** 2
            P[ROLL, ROLL] = P[PITCH, PITCH] = tilt_var + imu.gyro_misalignment_sigma_rad ** 2 + (0.02 / self.g) ** 2
        else:
            P[ROLL, ROLL] = P[PITCH, PITCH] = 0.2 ** 2
        P[0, 0] = P[1, 1] = P[2, 2] = 1e-10
        P[YAW, YAW] = 1e-10
        P[V, V] = 0.05 ** 2
        for i in range(7, 10):
            P[i, i] = imu.gyro_bias_sigma ** 2
        P[BAX, BAX] = P[BAY, BAY] = imu.accel_bias_sigma ** 2
        P[SGZ, SGZ] = imu.gyro_scale_sigma ** 2
        P[MGX, MGX] = P[MGY, MGY] = imu.gyro_misalignment_sigma_rad ** 2
        if self.pipe:
            pipe = self.s.pipe
            psi0 = pipe.start_lateral_offset_m / self.floor_radius_m
            x[YA] = -math.radians(pipe.start_heading_deg)  # CCS1 x is the start heading
            x[AY] = -self.rho0 * math.sin(psi0)
            x[KC] = pipe.creep_mps_per_rad
            P[YA, YA] = math.radians(pipe.start_heading_sigma_deg) ** 2
            P[PA, PA] = math.radians(pipe.slope_sigma_deg) ** 2
            P[AY, AY] = (pipe.start_lateral_sigma_m * self.rho0 / self.floor_radius_m) ** 2
            P[KC, KC] = (pipe.creep_sigma_fraction * pipe.creep_mps_per_rad) ** 2
        self.x, self.P, self.t_ns, self.initialised = x, P, t_ns, True
        self._heading_anchored = False
        self._cov_dt = 0.0

    # -- prediction -------------------------------------------------------------------------------
    def _rates(self, gyro: np.ndarray, derivatives: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Body rates from a gyro sample: bias removed, the z axis' scale factor, and the share
        of the z rate the x and y axes see (the z axis tilted on the die). Also their derivatives
        by [bias x, y, z, scale, misalignment x, y] (3 x 6)."""
        x = self.x
        r = gyro - x[BG]
        s, mx, my = x[SGZ], x[MGX], x[MGY]
        wz = r[2] * (1.0 - s)
        w = np.array([r[0] - mx * wz, r[1] - my * wz, wz])
        if not derivatives:
            return w, None
        dw = np.array([[-1.0, 0.0, mx * (1.0 - s), mx * r[2], -wz, 0.0],
                       [0.0, -1.0, my * (1.0 - s), my * r[2], 0.0, -wz],
                       [0.0, 0.0, -(1.0 - s), -r[2], 0.0, 0.0]])
        return w, dw

    def predict_to(self, t_ns: int) -> None:
        assert self.t_ns is not None
        dt = (t_ns - self.t_ns) * NS
        if dt <= 0:
            return
        if dt > self.s.max_dt_s:
            self.counters["long_gaps"] += 1
        inertial = self.last_imu_ns is not None and (t_ns - self.last_imu_ns) * NS <= self.s.imu_timeout_s
        if not inertial:
            self._propagate_covariance()
        while dt > 1e-12:
            step = min(dt, self.s.max_dt_s)
            self._propagate(step) if inertial else self._propagate_wheels_only(step)
            dt -= step
        self.t_ns = t_ns

    def _propagate_wheels_only(self, dt: float) -> None:
        """No IMU (stale or absent): dead reckoning, attitude held, yaw from the wheels."""
        x = self.x
        th, psi, v = x[PITCH], x[YAW], x[V]
        cth, sth, cpsi, spsi = math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
        F = self._I.copy()
        F[0, PITCH], F[0, YAW], F[0, V] = -v * cpsi * sth * dt, -v * spsi * cth * dt, cpsi * cth * dt
        F[1, PITCH], F[1, YAW], F[1, V] = -v * spsi * sth * dt, v * cpsi * cth * dt, spsi * cth * dt
        F[2, PITCH], F[2, V] = -v * cth * dt, -sth * dt
        ds = v * dt
        x[0] += cpsi * cth * ds
        x[1] += spsi * cth * ds
        x[2] += -sth * ds
        x[YAW] += self._wheel_yaw_rate * dt
        self.travelled_m += ds
        self.yaw_rate = self._wheel_yaw_rate
        q = np.zeros(N)
        q[0:3] = 1e-8
        q[YAW] = (self.s.wheels.yaw_rate_sigma_radps + self.s.wheels.yaw_rate_sigma_fraction
                  * abs(self._wheel_yaw_rate)) ** 2
        q[V] = self.s.wheels_only_accel_mps2 ** 2
        P = F @ self.P @ F.T
        P[np.diag_indices(N)] += q * dt
        self.P = P

    def _propagate(self, dt: float) -> None:
        """The mean at the IMU rate; the covariance is carried forward in one step per encoder
        interval (`_propagate_covariance`), linearised there: at 20 Hz the linearisation error is
        far below the noise, and the covariance step is what costs."""
        x, g = self.x, self.g
        th, psi, v = x[PITCH], x[YAW], x[V]
        phi = x[ROLL]
        w, _ = self._rates(self.gyro, derivatives=False)
        f = self.accel
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        tth = sth / cth
        u = sphi * w[1] + cphi * w[2]
        wp = cphi * w[1] - sphi * w[2]
        vdot = f[0] - x[BAX] - g * x[MGX] + g * sth
        direction = self._direction(th, psi)
        ds = (v + 0.5 * vdot * dt) * dt
        x[0:3] += direction * ds
        x[ROLL] += (w[0] + u * tth) * dt
        x[PITCH] += wp * dt
        x[YAW] += u / cth * dt
        x[V] += vdot * dt
        self.travelled_m += ds
        self.yaw_rate = u / cth
        # time integrals of the held samples over the encoder interval: compared with the wheels'
        # own integrals over exactly the same span
        self._int_time += dt
        self._int_gyro += self.gyro * dt
        self._int_accel += f * dt
        self._int_grav_y += (f[1] - v * w[2]) * dt
        self._cov_dt += dt
        if self._cov_dt >= self.s.covariance_step_s:
            self._propagate_covariance()

    def _direction(self, th: float, psi: float) -> np.ndarray:
        """Where base_link moves per metre rolled: along the body x axis, its sideways part (on a
        pipe's curved floor) scaled by rho_b / R."""
        cth, sth, cpsi, spsi = math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
        direction = np.array([cpsi * cth, spsi * cth, -sth])
        if self._lateral_shrink:
            e = self._lateral_dir
            direction -= self._lateral_shrink * e * (e @ direction)
        return direction

    def _propagate_covariance(self) -> None:
        dt = self._cov_dt
        if dt <= 0.0:
            return
        self._cov_dt = 0.0
        x, g, imu = self.x, self.g, self.s.imu
        phi, th, psi, v = x[ROLL], x[PITCH], x[YAW], x[V]
        w, dw = self._rates(self.gyro)
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        spsi, cpsi = math.sin(psi), math.cos(psi)
        tth = sth / cth
        u = sphi * w[1] + cphi * w[2]
        wp = cphi * w[1] - sphi * w[2]
        direction = np.array([cpsi * cth, spsi * cth, -sth])
        d_pitch = np.array([-cpsi * sth, -spsi * sth, -cth])
        d_yaw = np.array([-spsi * cth, cpsi * cth, 0.0])
        if self._lateral_shrink:
            e = self._lateral_dir
            k = self._lateral_shrink
            direction = direction - k * e * (e @ direction)
            d_pitch = d_pitch - k * e * (e @ d_pitch)
            d_yaw = d_yaw - k * e * (e @ d_yaw)
        # F = I + B: only the rows of position, attitude and speed move
        B = np.zeros((7, N))
        B[0:3, PITCH] = v * d_pitch * dt
        B[0:3, YAW] = v * d_yaw * dt
        B[0:3, V] = direction * dt
        B[ROLL, ROLL] = wp * tth * dt
        B[ROLL, PITCH] = u / cth ** 2 * dt
        B[PITCH, ROLL] = -u * dt
        B[YAW, ROLL] = wp / cth * dt
        B[YAW, PITCH] = u * sth / cth ** 2 * dt
        # attitude rates [roll', pitch', yaw'] = A w, and w depends on the biases, the scale
        # factor and the misalignment (dw)
        A = np.array([[1.0, sphi * tth, cphi * tth], [0.0, cphi, -sphi], [0.0, sphi / cth, cphi / cth]])
        B[ROLL:YAW + 1, RATE_COLUMNS] = (A @ dw) * dt
        B[V, PITCH] = g * cth * dt
        B[V, BAX] = -dt
        B[V, MGX] = -g * dt
        # P' = (I + B) P (I + B)^T with B nonzero in 7 rows only
        P = self.P
        BP = B @ P                                  # (7, N)
        P = P.copy()
        P[:7, :] += BP
        P[:, :7] += BP.T
        P[:7, :7] += BP @ B.T
        self.P = P
        q = self._q
        q[V] = imu.accel_noise_density ** 2 + imu.vibration_density ** 2
        P[self._diag] += q * dt

    # -- inputs ---------------------------------------------------------------------------------
    def on_imu(self, t_ns: int, accel: tuple[float, float, float], gyro: tuple[float, float, float]) -> None:
        a = np.asarray(accel, dtype=np.float64) - self._accel_cal
        w = np.asarray(gyro, dtype=np.float64) - self._gyro_cal
        if not self.initialised or (not self._tilt_from_gravity and self.travelled_m == 0.0
                                    and self.x[V] == 0.0):
            # (again if an encoder sample came first and the robot has not moved yet)
            position = self.x[POS].copy()
            self.initialise(t_ns if self.t_ns is None else self.t_ns, a)
            self.x[POS] = position
        self.predict_to(t_ns)
        self.gyro, self.accel = w, a
        self.last_imu_ns = t_ns

    def _reset_accumulators(self) -> None:
        self._int_time = 0.0
        self._int_gyro = np.zeros(3)
        self._int_accel = np.zeros(3)
        self._int_grav_y = 0.0

    def on_encoders(self, t_ns: int, left_rad: float, right_rad: float, v_set: float, w_set: float) -> None:
        if not self.initialised:
            self.initialise(t_ns, None)
        self.predict_to(t_ns)
        self._propagate_covariance()
        prev, self._prev_enc = self._prev_enc, (t_ns, left_rad, right_rad)
        if prev is None or t_ns <= prev[0]:
            return
        dt = (t_ns - prev[0]) * NS
        self._wheel_updates(t_ns, prev, left_rad, right_rad, v_set, w_set, dt)
        if self.pipe:
            rolled = self.s.geometry.wheel_radius_m * abs(left_rad - prev[1] + right_rad - prev[2]) / 2.0
            self._pipe_constraint(dt, rolled)

    def _wheel_updates(self, t_ns: int, prev: tuple[int, float, float], left_rad: float, right_rad: float,
                       v_set: float, w_set: float, dt: float) -> None:
        geo, wheels = self.s.geometry, self.s.wheels
        dl, dr = left_rad - prev[1], right_rad - prev[2]
        v_w = geo.wheel_radius_m * (dl + dr) / (2.0 * dt)
        w_w = geo.wheel_radius_m * (dr - dl) / (geo.track_width_m * geo.effective_track_factor * dt)
        self._wheel_yaw_rate = w_w
        if self._int_time == 0.0:
            # no IMU over this interval: the wheels are all there is
            self.counters["wheels_only"] += 1
            self._update_scalar(V, v_w, (wheels.speed_sigma_mps + wheels.speed_sigma_fraction * abs(v_w)) ** 2)
            self.slip = False
            return
        span = self._int_time
        mean_gyro = self._int_gyro / span if span > 0 else self.gyro
        mean_accel = self._int_accel / span if span > 0 else self.accel
        mean_grav_y = self._int_grav_y / span if span > 0 else self.accel[1]
        self._reset_accumulators()

        if v_set != 0.0:
            self._v_zero_since = None
        elif self._v_zero_since is None:
            self._v_zero_since = prev[0]
        # Standstill: set-point zero and wheels still, both for the settle time (the motors coast).
        if v_set != 0.0 or w_set != 0.0 or dl != 0.0 or dr != 0.0:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = prev[0]
        if self._still_since is None:
            settled = False
        elif not self._moved:
            settled = True  # the start: the robot is at rest by definition of CCS1, nothing coasts
        else:
            settled = (t_ns - self._still_since) * NS >= self.s.standstill_settle_s
        if self._still_since is None:
            self._moved = True
        if settled:
            # a turn on the spot is over once the wheels have stood still: the floor constraints
            # hold again (after a half turn they read the slope from the other side)
            self._spot_turn = False
            self._standstill(dt, mean_gyro, mean_accel)
            self._set_slip(t_ns, False)
            self._wheel_heading(left_rad, right_rad, dl, dr, False)
            return

        # slip test against the nominal wheel noise
        r_v = (wheels.speed_sigma_mps + wheels.speed_sigma_fraction * abs(v_w)) ** 2
        innovation = v_w - self.x[V]
        nis = innovation ** 2 / (self.P[V, V] + r_v)
        gyro_yaw_rate = (mean_gyro[2] - self.x[9]) * (1.0 - self.x[SGZ])
        yaw_gate = self.s.slip.yaw_gate_radps + self.s.slip.yaw_gate_fraction * abs(gyro_yaw_rate)
        # Hysteresis: a slip starts beyond the gate and lasts until the wheels agree within the
        # (tighter) release bound, tested against the filter's own, growing, speed variance.
        # Only wheels turning faster than the robot moves (spin) start a slip: wheels slower than
        # the IMU's speed mostly mean the IMU has drifted, and the wheels should win.
        if self.slip:
            speed_disagrees = nis > self.s.slip.release_nis
        else:
            speed_disagrees = nis > self.s.slip.speed_gate_nis and innovation * v_w > 0.0
        disagree = speed_disagrees or abs(w_w - gyro_yaw_rate) > yaw_gate
        was_slipping = self.slip
        slipping = self._set_slip(t_ns, disagree)

        if slipping and not was_slipping:
            # The ramp into a slip stays under the gate for a sample or two and pulls v towards
            # the wheels; take those corrections back out, the IMU carried v correctly meanwhile.
            self.x[V] -= sum(dv for t, dv in self._recent_dv if (t_ns - t) * NS <= self.s.slip.onset_lookback_s)
            self._recent_dv.clear()
        v_before = self.x[V]
        self._update_scalar(V, v_w, r_v * (self.s.slip.inflation if slipping else 1.0))
        if not slipping:
            self._recent_dv.append((t_ns, self.x[V] - v_before))
        self._spot_turn = self._v_zero_since is not None and (t_ns - self._v_zero_since) * NS >= self.s.standstill_settle_s
        if self._spot_turn:
            # A turn on the spot: the board holds the wheels at -+w B/2, so the robot does not
            # travel, even if they slip (they spin against each other); the set-point says so
            # without the ticks' quantisation (a tick a wheel per sample is mm/s at 20 Hz).
            self._update_scalar(V, 0.0, self.s.spot_turn_speed_sigma_mps ** 2)
        self._wheel_heading(left_rad, right_rad, dl, dr, slipping)
        imu = self.s.imu
        r_g = (imu.accel_noise_density ** 2 + imu.vibration_density ** 2) / dt + 0.02 ** 2
        self._gravity_y(float(mean_grav_y), r_g)

    def _wheel_heading(self, left_rad: float, right_rad: float, dl: float, dr: float, slipping: bool) -> None:
        geo, wheels = self.s.geometry, self.s.wheels
        if wheels.heading_tick_sigma <= 0:
            return
        k = geo.wheel_radius_m / (geo.track_width_m * geo.effective_track_factor)
        heading = k * (right_rad - left_rad)
        if not self._heading_anchored:
            # offset = yaw - wheel heading, known exactly where the filter's yaw is (the start)
            self.x[WHO] = self.x[YAW] - heading
            self.P[WHO, :] = self.P[YAW, :]
            self.P[:, WHO] = self.P[:, YAW]
            self.P[WHO, WHO] = self.P[YAW, YAW]
            self._heading_anchored = True
            return
        turned = abs(k * (dr - dl))
        rolled = geo.wheel_radius_m * abs(dl + dr) / 2.0
        # The skid of a turn is systematic (the effective track of this floor), so the offset's
        # error grows with the angle of the whole turn, not as a random walk of its steps: the
        # variance added makes it (fraction x angle turned so far in this turn) squared.
        if turned < self.s.wheels.turn_end_rad:
            self._turn_accum = 0.0
        q_turn = wheels.heading_skid_fraction ** 2 * ((self._turn_accum + turned) ** 2 - self._turn_accum ** 2)
        self._turn_accum += turned
        q = q_turn + wheels.heading_walk_per_m ** 2 * rolled
        if slipping:
            q += wheels.heading_slip_sigma ** 2
        self.P[WHO, WHO] += q
        # the wheel heading's own error: one tick on each wheel, uniform
        tick = self.tick_rad
        r = 2.0 * (k * tick) ** 2 / 12.0 + wheels.heading_tick_sigma ** 2
        h = np.zeros((1, N))
        h[0, YAW], h[0, WHO] = 1.0, -1.0
        self._update(np.array([heading]), np.array([self.x[YAW] - self.x[WHO]]), h, np.array([[r]]))

    def _standstill(self, dt: float, mean_gyro: np.ndarray, mean_accel: np.ndarray) -> None:
        imu = self.s.imu
        self.counters["zupt"] += 1
        self._update_scalar(V, 0.0, self.s.zupt_speed_sigma_mps ** 2)
        H = np.zeros((3, N))
        H[0, 7] = H[1, 8] = H[2, 9] = 1.0
        r_rate = imu.gyro_noise_density ** 2 / dt + 1e-5 ** 2
        # standing still on a curved floor off the bottom line, the robot still rolls back
        # (the creep): that rate is not the gyro's bias
        self._update(mean_gyro, self.x[BG] + self._creep_rate, H, np.eye(3) * r_rate)
        # Gravity at rest, x and y axes: first order in pitch and roll. The z axis is left out: it
        # is second order in the tilt and carries its own bias, which would read as a tilt.
        phi, th = self.x[ROLL], self.x[PITCH]
        sphi, cphi, sth, cth = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
        g = self.g
        h = np.array([-g * sth + self.x[BAX] + g * self.x[MGX], g * cth * sphi + self.x[BAY] + g * self.x[MGY]])
        H = np.zeros((2, N))
        H[0, PITCH], H[0, BAX] = -g * cth, 1.0
        H[1, ROLL], H[1, PITCH], H[1, BAY] = g * cth * cphi, -g * sth * sphi, 1.0
        H[0, MGX] = H[1, MGY] = g
        r_acc = imu.accel_noise_density ** 2 / dt + 0.005 ** 2
        self._update(mean_accel[:2], h, H, np.eye(2) * r_acc)

    def _gravity_y(self, z: float, r: float) -> None:
        """Roll from the lateral specific force while driving (centripetal v w_z removed)."""
        phi, th = self.x[ROLL], self.x[PITCH]
        g = self.g
        h = np.array([g * math.cos(th) * math.sin(phi) + self.x[BAY] + g * self.x[MGY]])
        H = np.zeros((1, N))
        H[0, ROLL] = g * math.cos(th) * math.cos(phi)
        H[0, PITCH] = -g * math.sin(th) * math.sin(phi)
        H[0, BAY] = 1.0
        H[0, MGY] = g
        self._update(np.array([z]), h, H, np.array([[r]]))

    def _set_slip(self, t_ns: int, disagree: bool) -> bool:
        cfg = self.s.slip
        was = self.slip
        if disagree:
            self._slip_last = t_ns
            if self._slip_since is None:
                self._slip_since = t_ns
        active = self._slip_last is not None and (t_ns - self._slip_last) * NS <= cfg.hold_s
        if active and self._slip_since is not None and (t_ns - self._slip_since) * NS > cfg.max_s:
            self.counters["slip_timeouts"] += 1
            active = False
            self._slip_last = None
        if not active:
            self._slip_since = None
        if active and not was:
            self.counters["slip_episodes"] += 1
        if active:
            self.counters["slip_samples"] += 1
        self.slip = active
        return active

    # -- the pipe ---------------------------------------------------------------------------------
    def _footprint_rho(self, cos2_heading: np.ndarray | float) -> np.ndarray | float:
        """Distance of base_link (the middle of the four wheel contacts) from the axis of a floor of
        radius R, at a heading whose cosine to the axis squared is cos2_heading."""
        return np.sqrt(self.floor_radius_m ** 2 - self._half_track_sq * cos2_heading
                       - self._half_base_sq * (1.0 - cos2_heading))

    def _pipe_eval(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """The pipe geometry of a batch of states (m, N): the three constraint residuals h (m, 3),
        base_link's angular position around the axis psi (0 on the bottom line, + left), the
        floor's lateral tangent there (m, 3, CCS1), the axis direction (m, 3) and rho_b (m,)."""
        m = X.shape[0]
        zero = np.zeros(m)
        r_axis = rpy_matrices(zero, X[:, PA], X[:, YA])
        r_body = rpy_matrices(X[:, ROLL], X[:, PITCH], X[:, YAW])
        r_axis_t = r_axis.transpose(0, 2, 1)
        rel = r_axis_t @ r_body                               # body axes in the pipe frame
        body_z, body_x_axial = rel[:, :, 2], rel[:, 0, 0]
        ay = X[:, AY]
        az = np.sqrt(np.maximum(self.rho0 ** 2 - ay ** 2, 0.0))
        d = (r_axis_t @ X[:, 0:3, None])[:, :, 0]              # base_link in the pipe frame
        dy, dz = d[:, 1] - ay, d[:, 2] - az
        psi = np.arctan2(dy, -dz)
        rho = np.hypot(dy, dz)
        tilt = np.arctan2(-body_z[:, 1], body_z[:, 2])
        rho_b = self._footprint_rho(body_x_axial ** 2)
        h = np.stack([body_z[:, 0], (tilt - psi + np.pi) % (2.0 * np.pi) - np.pi, rho - rho_b], axis=1)
        tangent = np.stack([zero, np.cos(psi), np.sin(psi)], axis=1)
        lateral = (r_axis @ tangent[:, :, None])[:, :, 0]
        return {"h": h, "psi": psi, "lateral": lateral, "axis": r_axis[:, :, 0], "rho_b": rho_b,
                "r_body": r_body, "sin_heading": rel[:, 1, 0]}

    def _pipe_constraint(self, dt: float, rolled_m: float) -> None:
        """Creep and sideways scaling (prediction), then the floor constraints (update)."""
        pipe = self.s.pipe
        x = self.x
        k = len(PIPE_COLUMNS)
        X = np.repeat(x[None, :], k + 1, axis=0)
        X[np.arange(1, k + 1), PIPE_COLUMNS] += FD_STEP
        g = self._pipe_eval(X)
        h0, psi0, e = g["h"][0], float(g["psi"][0]), g["lateral"][0]
        dh = (g["h"][1:] - h0).T / FD_STEP                  # (3, k)
        if abs(float(g["sin_heading"][0])) < self.s.pipe.coupling_heading_sin:
            # Heading along the axis, the roll constraint depends on the pitch only through
            # sin(heading - axis), which is then the filter's noise, not a signal: linearised at
            # it, the noise correlates with the lateral drift and leaks into the one direction no
            # sensor sees before the turnaround (pitch, slope and the accelerometer's x offset
            # together). The coupling is kept where it is real: turning.
            dh[1, PIPE_COLUMNS.index(PITCH)] = 0.0
            dh[0, PIPE_COLUMNS.index(ROLL)] = 0.0
        dpsi = (g["psi"][1:] - psi0) / FD_STEP              # (k,)

        # creep back towards the bottom line: base_link moves -creep sin(psi) rho_b / R sideways;
        # and base_link rides the floor: as the heading turns, the footprint's chord moves it
        # towards or away from the axis (rho_b), a kinematic consequence, not a measurement
        shrink = float(g["rho_b"][0]) / self.floor_radius_m
        kc = x[KC]
        step = -kc * math.sin(psi0) * shrink * dt
        radial = dh[2, 0:3]                                  # d rho / d position: the outward unit
        x0 = x.copy()
        x[0:3] += step * e - h0[2] * radial
        # F = I + B, B nonzero in the position rows only
        B = np.zeros((3, N))
        B[:, PIPE_COLUMNS] = np.outer(e, -kc * math.cos(psi0) * shrink * dt * dpsi) - np.outer(radial, dh[2])
        B[:, KC] = -math.sin(psi0) * shrink * dt * e
        BP = B @ self.P
        P = self.P.copy()
        P[0:3, :] += BP
        P[:, 0:3] += BP.T
        P[0:3, 0:3] += BP @ B.T + pipe.lateral_walk_mps_rts ** 2 * dt * np.outer(e, e)
        P[YA, YA] += pipe.axis_wander_per_sqrt_m ** 2 * rolled_m
        P[PA, PA] += pipe.axis_wander_per_sqrt_m ** 2 * rolled_m
        self.P = P
        self._lateral_dir, self._lateral_shrink = e, 1.0 - shrink
        psi_rate = -kc * math.sin(psi0) / self.floor_radius_m
        self._creep_rate = psi_rate * (g["r_body"][0].T @ g["axis"][0])

        H = np.zeros((3, N))
        H[:, PIPE_COLUMNS] = dh
        h = h0 + H @ (x - x0)
        r = np.array([pipe.tilt_sigma_rad, pipe.tilt_sigma_rad, pipe.radial_sigma_m]) ** 2
        # Turning on the spot the robot stays where it is, on the same floor: the tilt constraints
        # would add nothing about the pipe, while their linearisation at the fast-changing
        # heading (with the gyro's misalignment still being learnt from the turn) drags the
        # axis estimate, and with it the lateral position, along. The reversal is used once the
        # turn is over: the accelerometer then reads the same floor from the other side.
        rows = [2] if self._spot_turn else [0, 1, 2]
        self._update(np.zeros(len(rows)), h[rows], H[rows], np.diag(r[rows]))

    # -- Kalman updates -------------------------------------------------------------------------
    def _correct(self, dx: np.ndarray) -> None:
        # The path length follows the along-track part of every position correction, so that
        # travelled_m stays the distance the position has advanced.
        th, psi = self.x[PITCH], self.x[YAW]
        heading = (math.cos(psi) * math.cos(th), math.sin(psi) * math.cos(th), -math.sin(th))
        self.travelled_m += heading[0] * dx[0] + heading[1] * dx[1] + heading[2] * dx[2]
        self.x += dx

    def _update_scalar(self, index: int, z: float, r: float) -> None:
        P = self.P
        ph = P[:, index].copy()
        s = ph[index] + r
        k = ph / s
        self._correct(k * (z - self.x[index]))
        self.P = self._joseph(P, k[:, None], ph[:, None], np.array([[ph[index]]]), np.array([[r]]))

    def _update(self, z: np.ndarray, h: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        P = self.P
        pht = P @ H.T                               # (N, m)
        hph = H @ pht                               # (m, m)
        S = hph + R
        K = np.linalg.solve(S, pht.T).T if S.shape[0] > 1 else pht / S[0, 0]
        self._correct(K @ (z - h))
        self.P = self._joseph(P, K, pht, hph, R)

    @staticmethod
    def _joseph(P: np.ndarray, K: np.ndarray, pht: np.ndarray, hph: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(I - K H) P (I - K H)^T + K R K^T (stays symmetric positive definite under the tight
        constraints), in O(N^2 m) from P H^T and H P H^T instead of two N^3 products."""
        kp = K @ pht.T                              # K H P
        out = P - kp - kp.T + K @ (hph + R) @ K.T
        return 0.5 * (out + out.T)

    # -- output ---------------------------------------------------------------------------------
    def healthy(self) -> bool:
        return math.isfinite(float(self.x.sum()) + float(self.P.sum()))

    def reset_keep_position(self) -> None:
        """After a numerical failure: start again from the last finite position, level, at rest."""
        self.counters["resets"] += 1
        t = self.t_ns if self.t_ns is not None else 0
        position = self.x[POS].copy() if np.all(np.isfinite(self.x[POS])) else np.zeros(3)
        kept = [i for i in (YA, PA, AY, KC) if math.isfinite(self.x[i]) and math.isfinite(self.P[i, i])]
        values, variances = self.x[kept].copy(), np.diag(self.P)[kept].copy()
        self.initialise(t, None)
        self.x[POS] = position
        self.P[0, 0] = self.P[1, 1] = self.P[2, 2] = 1.0
        self.x[kept] = values  # the pipe stays where it was
        self.P[kept, kept] = variances

    @property
    def rpy(self) -> tuple[float, float, float]:
        return float(self.x[ROLL]), float(self.x[PITCH]), wrap_pi(float(self.x[YAW]))

    @property
    def covariance_diag(self) -> tuple[float, float, float, float, float, float]:
        d = np.diag(self.P)
        return tuple(float(max(v, 0.0)) for v in d[:6])  # type: ignore[return-value]
