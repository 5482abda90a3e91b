"""Pure core of the segmenter: one RingSegmentation per PointBatch.

Per ring:
1. project the usable points on the plane perpendicular to the pipe axis (sliding-window fit of
   the ring centres seen so far, `pipescan.analysis.axis`);
2. RANSAC circle (eq. 19, threshold = TVS error) -> Taubin -> geometric refit on a ~3 sigma band
   (`pipescan.analysis.circle`);
3. a ring that covers only part of the circumference (one pass sees one half) is fitted again
   together with the other passes' wall points at its chainage; the joint circle is kept when the
   two halves agree (their joint noise is not worse than the ring's own);
4. labels per eq. 20: within the band inlier; beyond the radius outer outlier (deleted); inside
   possible defect, of which those farther than Z from both adjacent internal outliers in scan
   order are spurious returns (deleted);
5. chainage, orientation (0 at 12 o'clock, clockwise looking downstream) and signed deviation
   (+ outward) of every point about the fitted axis.

Every ring produces a message, also one whose fit failed (radius 0, no inliers), so that a pass
end always propagates downstream. `segment_many` does the same for a run of rings with one set
of vectorised calls (the offline `pipescan analyze` feeds it chunks of a cloud; the live service
calls it with one ring); the axis is taken once per call.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from pipescan.analysis.axis import AxisWindow, PipeFrame, orientation_deg
from pipescan.analysis.circle import CircleFits, coverage_deg, fit_circles, seed_of
from pipescan.errors import RejectedMessage
from pipescan.runtime import Emit, ServiceCore
from schemas import (FLAG_INVALID, FLAG_UNRELIABLE_MOTION, LABEL_INLIER, LABEL_OUTER_OUTLIER,
                     LABEL_POSSIBLE_DEFECT, LABEL_SPURIOUS, LABEL_UNRELIABLE, RING_LAYOUT, Message, PointBatch,
                     RingSegmentation, RingTable)

from .config import SegmenterSettings

_BUCKET_M = 0.05


def ring_seed(batch: PointBatch, salt: int = 0) -> int:
    """RANSAC seed from the ring's identity, so that a replay draws the same samples."""
    return seed_of(batch.scan_id, batch.ring_id, batch.pass_index, batch.stamp_ns, salt)


def spurious_by_z_rule(xyz: np.ndarray, internal: np.ndarray, ring_of: np.ndarray, z_m: float) -> np.ndarray:
    """The paper's neighbourhood rule within each ring: an internal outlier whose adjacent
    internal outliers in scan order (previous and next, same ring) are both farther than Z is a
    spurious return. Points are in ring-then-scan order; returns the mask of spurious points."""
    idx = np.flatnonzero(internal)
    out = np.zeros(len(xyz), dtype=bool)
    if len(idx) == 0:
        return out
    d = np.diff(xyz[idx], axis=0)
    gaps = np.sqrt((d * d).sum(axis=1))
    gaps[ring_of[idx[1:]] != ring_of[idx[:-1]]] = np.inf
    far_prev = np.concatenate(([True], gaps > z_m))
    far_next = np.concatenate((gaps > z_m, [True]))
    out[idx[far_prev & far_next]] = True
    return out


class JoinStore:
    """Wall points of partial rings by chainage bucket, to complete other passes' rings."""

    def __init__(self, max_points: int) -> None:
        self.max_points = max_points
        self.points = 0
        self._buckets: dict[int, list[tuple[int, np.ndarray]]] = {}
        self._order: list[tuple[int, int]] = []

    def add(self, pass_index: int, s_mid: float, xyz: np.ndarray) -> None:
        if self.max_points <= 0 or len(xyz) == 0:
            return
        key = int(np.floor(s_mid / _BUCKET_M))
        self._buckets.setdefault(key, []).append((pass_index, xyz))
        self._order.append((key, len(xyz)))
        self.points += len(xyz)
        while self.points > self.max_points and self._order:  # forget the oldest first
            old_key, count = self._order.pop(0)
            bucket = self._buckets.get(old_key)
            if bucket:
                bucket.pop(0)
                if not bucket:
                    del self._buckets[old_key]
            self.points -= count

    def near(self, pass_index: int, s_lo: float, s_hi: float) -> list[np.ndarray]:
        out = []
        for key in range(int(np.floor(s_lo / _BUCKET_M)) - 1, int(np.floor(s_hi / _BUCKET_M)) + 2):
            for other_pass, xyz in self._buckets.get(key, ()):
                if other_pass != pass_index:
                    out.append(xyz)
        return out


@dataclass
class _Ring:
    batch: PointBatch
    xyz: np.ndarray
    light: np.ndarray
    finite: np.ndarray
    usable: np.ndarray
    point_index: np.ndarray


class Core(ServiceCore):
    settings: SegmenterSettings

    def __init__(self, settings: SegmenterSettings) -> None:
        super().__init__(settings)
        s = settings
        self.threshold_m = s.threshold_mm * 1e-3
        r_nom = s.nominal_diameter_mm * 0.5e-3
        self.radius_bounds = (r_nom * (1 - s.radius_tolerance), r_nom * (1 + s.radius_tolerance))
        self.axis = AxisWindow(np.asarray(s.default_axis, dtype=np.float64), s.axis_window_m,
                               s.axis_min_span_m, s.axis_max_tilt_deg)
        self.store = JoinStore(s.join_store_max_points)
        self.rings = 0
        self.failed = 0
        self.joined = 0

    # -- input checks ----------------------------------------------------------------------------
    @staticmethod
    def _ring(batch: PointBatch) -> _Ring:
        # the table's layout and size are validated with the message: columns agree in length
        pts = batch.points
        n = pts.rows
        xyz = pts["xyz_m"]
        point_index = pts["point_index"]
        light = pts["light"]
        flags = pts["flags"]
        f3 = np.isfinite(xyz)
        finite = f3[:, 0] & f3[:, 1] & f3[:, 2]  # .all(axis=1), without a reduction per row
        if not finite[(flags & FLAG_INVALID) == 0].all():
            raise RejectedMessage("nan_points", "non-finite coordinates on points not flagged invalid")
        if not np.isfinite(light).all():
            raise RejectedMessage("nan_light", "non-finite light values")
        if n > 1 and (point_index[1:] < point_index[:-1]).any():  # scan order matters (Z rule)
            order = np.argsort(point_index, kind="stable")
            xyz, light, flags, finite = xyz[order], light[order], flags[order], finite[order]
            point_index = point_index[order]
        usable = finite & ((flags & (FLAG_INVALID | FLAG_UNRELIABLE_MOTION)) == 0)
        return _Ring(batch, xyz, light, finite, usable, point_index)

    # -- service entry -----------------------------------------------------------------------------
    def on_message(self, stream: str, message: Message) -> Iterable[Emit]:
        if not isinstance(message, PointBatch):
            return ()
        return [("analysis/rings", self.segment_many([message])[0])]

    def segment(self, batch: PointBatch) -> RingSegmentation:
        return self.segment_many([batch])[0]

    def segment_many(self, batches: Sequence[PointBatch]) -> list[RingSegmentation]:
        """Segment consecutive rings (in input order) with one vectorised pass."""
        s = self.settings
        rings = [self._ring(b) for b in batches]
        counts = np.array([len(r.xyz) for r in rings], dtype=np.int64)
        xyz = np.concatenate([r.xyz for r in rings]) if len(rings) > 1 else rings[0].xyz
        finite = np.concatenate([r.finite for r in rings]) if len(rings) > 1 else rings[0].finite
        usable = np.concatenate([r.usable for r in rings]) if len(rings) > 1 else rings[0].usable
        ring_of = np.repeat(np.arange(len(rings)), counts)
        all_finite = bool(finite.all())
        xyz_f = xyz if all_finite else np.where(finite[:, None], xyz, 0.0)
        step = max(1, len(xyz) // 512)  # where along the axis this run is: a sample is enough
        sample = xyz_f[::step][usable[::step]]
        s_guess = float((sample @ self.axis.default_dir).mean()) if len(sample) else 0.0
        direction, _ = self.axis.line_near(s_guess)
        frame = PipeFrame.about(direction)
        s_ax, yz = frame.project(xyz_f)

        # -- fit the usable points of every ring with enough of them --------------------------
        use_counts = np.bincount(ring_of[usable], minlength=len(rings))
        fitted = use_counts >= s.min_ring_points
        sel = usable & fitted[ring_of]
        fits = None
        if fitted.any():
            seeds = np.array([ring_seed(r.batch) for r, f in zip(rings, fitted) if f], dtype=np.uint64)
            fits = fit_circles(yz[sel], use_counts[fitted], seeds, self.threshold_m, s.iterations,
                               s.band_sigmas, self.radius_bounds, s.refine_rounds, s.min_ring_points,
                               max_fit_points=s.max_fit_points)
        n_rings = len(rings)
        bounds = np.concatenate(([0], np.cumsum(counts)))
        ok = np.zeros(n_rings, dtype=bool)
        centre = np.zeros((n_rings, 2))
        radius = np.zeros(n_rings)
        rsig = np.zeros(n_rings)
        rms = np.zeros(n_rings)
        sigma = np.zeros(n_rings)
        band = np.zeros(n_rings)
        if fits is not None:
            idx = np.flatnonzero(fitted)
            ok[idx] = fits.ok
            centre[idx], radius[idx], rsig[idx] = fits.centre, fits.radius, fits.radius_sigma
            rms[idx], sigma[idx], band[idx] = fits.rms, fits.sigma, fits.band
        self.rings += n_rings

        # -- residuals of every point about its ring's circle ------------------------------------
        # (per-ring values at every point by a repeat: cheaper than a gather by ring_of)
        dy = yz[:, 0] - np.repeat(centre[:, 0], counts)
        dz = yz[:, 1] - np.repeat(centre[:, 1], counts)
        e = np.sqrt(dy * dy + dz * dz) - np.repeat(radius, counts)
        ok_pt = np.repeat(ok, counts)
        in_band = usable & ok_pt & (np.abs(e) <= np.repeat(band, counts))
        wall = in_band
        # coverage from a stride of the wall points (0.5 degree bins need no more than ~1500)
        cstep = max(1, int(counts.max()) // 1500)
        cw = np.flatnonzero(wall[::cstep]) * cstep
        cov = coverage_deg(np.arctan2(dz[cw], dy[cw]), np.bincount(ring_of[cw], minlength=n_rings),
                           s.coverage_gap_deg)
        nb = np.maximum(np.bincount(ring_of[wall], minlength=n_rings), 1)
        s_mid = np.bincount(ring_of[wall], weights=s_ax[wall], minlength=n_rings) / nb

        # -- partial rings: fit again with the other passes' wall points -------------------------
        for k in np.flatnonzero(ok & (cov < s.join_below_coverage_deg)):
            joint = self._joint_fit(rings[k].batch, frame, yz[ring_of == k][rings[k].usable], float(s_mid[k]),
                                    float(sigma[k]))
            mask_k = ring_of == k
            self.store.add(rings[k].batch.pass_index, float(s_mid[k]), xyz[mask_k & wall])
            if joint is None:
                continue
            fit_j, cov_j = joint
            self.joined += 1
            centre[k], radius[k], rsig[k] = fit_j.centre[0], fit_j.radius[0], fit_j.radius_sigma[0]
            rms[k], sigma[k], band[k], cov[k] = fit_j.rms[0], fit_j.sigma[0], fit_j.band[0], cov_j
            dy[mask_k] = yz[mask_k, 0] - centre[k, 0]
            dz[mask_k] = yz[mask_k, 1] - centre[k, 1]
            e[mask_k] = np.sqrt(dy[mask_k] ** 2 + dz[mask_k] ** 2) - radius[k]

        # -- labels (eq. 20 and the Z rule) ---------------------------------------------------
        band_pt = np.repeat(band, counts)
        lab = np.where(e > band_pt, LABEL_OUTER_OUTLIER,
                       np.where(e < -band_pt, LABEL_POSSIBLE_DEFECT, LABEL_INLIER)).astype(np.uint8)
        good_pt = usable & ok_pt
        lab[spurious_by_z_rule(xyz, good_pt & (lab == LABEL_POSSIBLE_DEFECT), ring_of,
                               s.z_neighbour_mm * 1e-3)] = LABEL_SPURIOUS
        label = np.where(good_pt, lab, LABEL_UNRELIABLE).astype(np.uint8)
        deviation = np.where(finite & ok_pt, e * 1e3, np.nan).astype(np.float32)

        # -- rings whose fit failed: orientation about the expected axis still locates light ------
        for k in np.flatnonzero(~ok):
            self.failed += 1
            mask_k = ring_of == k
            fin_k = mask_k & finite
            s_mid[k] = float(s_ax[fin_k].mean()) if fin_k.any() else 0.0
            _, point = self.axis.line_near(float(s_mid[k]))
            if point is not None:
                _, c_yz = frame.project(point[None, :])
                centre[k] = c_yz[0]
            elif fin_k.any():
                centre[k] = yz[fin_k].mean(axis=0)
            dy[mask_k] = yz[mask_k, 0] - centre[k, 0]
            dz[mask_k] = yz[mask_k, 1] - centre[k, 1]
        orient = orientation_deg(dy, dz)
        orient = (orient if all_finite else np.where(finite, orient, 0.0)).astype(np.float32)
        orient[orient >= 360.0] = 0.0  # float32 rounding of 359.99999
        chain = s.start_chainage_m + s_ax
        if not all_finite:
            chain = np.where(finite, chain, np.nan)
        inliers = np.bincount(ring_of[in_band], minlength=n_rings)

        out = []
        centres3 = [frame.lift(centre[k], float(s_mid[k])) for k in range(n_rings)]
        for k in range(n_rings):
            if ok[k]:
                self.axis.add(float(s_mid[k]), centres3[k])
        # the axis line of this run of rings (one fit for the run, as for its frame)
        _, point = self.axis.line_near(float(np.mean(s_mid)))
        for k, ring in enumerate(rings):
            centre3 = centres3[k]
            a, b = bounds[k], bounds[k + 1]
            batch = ring.batch
            if point is not None:  # the point of the axis line at this ring
                axis_point = point + (float(s_mid[k]) - float(point @ frame.axis)) * frame.axis
            else:
                axis_point = centre3
            values = (float(s_mid[k]),) + ((float(radius[k]), float(rms[k]), float(cov[k])) if ok[k] else ())
            if not all(np.isfinite(values)) or not np.isfinite(axis_point).all() or not np.isfinite(centre3).all():
                raise RejectedMessage("fit_not_finite", f"ring {batch.ring_id}: a fitted value is not finite")
            out.append(RingSegmentation.model_construct(
                schema_name=RingSegmentation.SCHEMA, schema_version=RingSegmentation.VERSION, seq=0,
                stamp_ns=batch.stamp_ns, scan_id=batch.scan_id, ring_id=batch.ring_id,
                pass_index=batch.pass_index, pass_kind=batch.pass_kind, side=batch.side,
                pass_end=batch.pass_end, chainage_m=s.start_chainage_m + float(s_mid[k]),
                axis_point_m=tuple(float(v) for v in axis_point),
                axis_dir=tuple(float(v) for v in frame.axis),
                centre_m=tuple(float(v) for v in centre3), radius_m=float(radius[k]) if ok[k] else 0.0,
                radius_sigma_m=float(rsig[k]) if ok[k] and np.isfinite(rsig[k]) else 0.0,
                fit_rms_m=float(rms[k]) if ok[k] else 0.0,
                coverage_deg=float(cov[k]) if ok[k] else 0.0,
                inliers=int(inliers[k]) if ok[k] else 0,
                # the bytes RingTable.from_columns packs, in RING_COLUMNS order, without its checks
                points=RingTable.model_construct(layout=RING_LAYOUT, rows=int(b - a), data=b"".join((
                    xyz[a:b].tobytes(), chain[a:b].tobytes(), orient[a:b].tobytes(), deviation[a:b].tobytes(),
                    label[a:b].tobytes(), ring.light.astype(np.float32, copy=False).tobytes(),
                    ring.point_index.astype(np.uint16, copy=False).tobytes())))))
        return out

    def _joint_fit(self, batch: PointBatch, frame: PipeFrame, yz_own: np.ndarray, s_mid: float,
                   own_sigma: float) -> tuple[CircleFits, float] | None:
        s = self.settings
        band = s.join_band_mm * 1e-3
        chunks = self.store.near(batch.pass_index, s_mid - band, s_mid + band)
        if not chunks:
            return None
        other = np.concatenate(chunks)
        s_other, yz_other = frame.project(other)
        keep = np.abs(s_other - s_mid) <= band
        n_other = int(keep.sum())
        if n_other < s.join_min_fraction * len(yz_own) or n_other < s.min_ring_points:
            return None
        both = np.concatenate((yz_own, yz_other[keep]))
        joint = fit_circles(both, np.array([len(both)]), np.array([ring_seed(batch, 1)], dtype=np.uint64),
                            self.threshold_m, s.iterations, s.band_sigmas, self.radius_bounds,
                            s.refine_rounds, s.min_ring_points, max_fit_points=s.max_fit_points)
        if not joint.ok[0] or joint.sigma[0] > s.join_max_sigma_ratio * max(own_sigma, 1e-7):
            return None
        c = joint.centre[0]
        res = np.sqrt((both[:, 0] - c[0]) ** 2 + (both[:, 1] - c[1]) ** 2) - joint.radius[0]
        wall = np.abs(res) <= joint.band[0]
        cov = coverage_deg(np.arctan2(both[wall, 1] - c[1], both[wall, 0] - c[0]),
                           np.array([int(wall.sum())]), s.coverage_gap_deg)
        return joint, float(cov[0])
