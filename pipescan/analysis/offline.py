"""Offline analysis of a point cloud file through the live services' cores.

The cloud (metres; x along the pipe axis = chainage, y left, z up) is cut into rings (the file's
`ring` column, or the gaps between scan rings along x, or slices of even width), ordered by
chainage and, within a ring, in scan order (`t`, else angle about the ring's centroid, which is
the order a spinning scanner produces). The rings travel as the PointBatch messages the cloud
assembler would publish, through the segmenter's and the defect classifier's cores in chunks
(`segment_many`, `process_many`: the same code as one ring at a time, vectorised over a chunk).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from pipescan.errors import InputError
from schemas import POINT_LAYOUT, DefectRecord, InspectionReport, PointBatch, PointTable, RingSegmentation

from .cloudio import CloudData
from .summary import RingStats, build_report, latest_defects

CHUNK_RINGS = 32
MAX_RING_POINTS = 60000
Progress = Callable[[int, int], None]


@dataclass
class AnalysisResult:
    report: InspectionReport
    table: RingStats
    rings_ok: int
    rings: int
    points: dict[str, np.ndarray] | None = None  # per-point results when asked to keep them
    defects_all: list = field(default_factory=list)


def check_cloud(cloud: CloudData, nominal_diameter_mm: float) -> None:
    """Refuse what cannot be a pipe in metres before spending time on it."""
    n = len(cloud)
    if n == 0:
        raise InputError(f"{cloud.path}: the cloud contains no points")
    # the total is finite when every coordinate is (a finite total that overflows is rechecked)
    bad = None if np.isfinite(cloud.xyz.sum()) else ~np.isfinite(cloud.xyz).all(axis=1)
    if bad is not None and bad.any():
        first = int(np.argmax(bad))
        raise InputError(f"{cloud.path}: {int(bad.sum())} of {n} points have NaN or infinite coordinates "
                         f"(first at row {first})")
    if cloud.light is not None and not np.isfinite(cloud.light).all():
        raise InputError(f"{cloud.path}: the light column holds NaN or infinite values")
    if n < 50:
        raise InputError(f"{cloud.path}: only {n} points; a pipe section needs at least a few rings of points")
    radius = _cross_section_radius(cloud.xyz)
    r_nom = nominal_diameter_mm / 2000.0
    ratio = radius / r_nom
    if 300.0 <= ratio <= 3000.0:
        raise InputError(f"{cloud.path}: coordinates look like millimetres: the cross-section radius is ~{radius:.4g} "
                         f"units for a nominal radius of {r_nom:.4g} m; the cloud must be in metres")
    if not 0.5 <= ratio <= 2.0:
        raise InputError(f"{cloud.path}: not a pipe of nominal diameter {nominal_diameter_mm:g} mm: the cross-section "
                         f"radius is ~{radius:.4g} m (x must run along the pipe axis, in metres)")


def _cross_section_radius(xyz: np.ndarray) -> float:
    """Median distance of the points from the centre of their cross-section, on up to 20 slices
    along x (robust to a tilted axis)."""
    step = max(1, len(xyz) // 50_000)
    p = xyz[::step]
    edges = np.quantile(p[:, 0], np.linspace(0, 1, 21))
    idx = np.clip(np.searchsorted(edges, p[:, 0], side="right") - 1, 0, 19)
    radii = []
    for k in np.unique(idx):
        q = p[idx == k]
        if len(q) < 10:
            continue
        c = 0.5 * (q[:, 1:].min(axis=0) + q[:, 1:].max(axis=0))
        radii.append(np.median(np.hypot(q[:, 1] - c[0], q[:, 2] - c[1])))
    return float(np.median(radii)) if radii else 0.0


def ring_ids(cloud: CloudData, ring_pitch_mm: float | None = None) -> np.ndarray:
    """A ring number for every point: the file's, else the scan rings found as gaps along x,
    else slices of even width along x."""
    if cloud.ring is not None:
        ring = cloud.ring
        lo, hi = int(ring.min()), int(ring.max())
        if hi - lo <= 4 * len(ring) + 1024:
            # ring numbers in a compact range (a scanner counts them): rank them by a table,
            # O(n) where np.unique sorts
            present = np.zeros(hi - lo + 1, dtype=bool)
            present[ring - lo] = True
            rank = np.cumsum(present) - 1
            return rank[ring - lo]
        _, inverse = np.unique(ring, return_inverse=True)
        return inverse.astype(np.int64)
    x = cloud.xyz[:, 0]
    if ring_pitch_mm is None:
        order = np.argsort(x, kind="stable")
        xs = x[order]
        gaps = np.diff(xs)
        if len(gaps) > 100:
            small = float(np.median(gaps))
            cut = gaps > max(1e-3, 50.0 * small)
            n_rings = int(cut.sum()) + 1
            if 3 <= n_rings and len(x) / n_rings >= 30:
                ids = np.empty(len(x), dtype=np.int64)
                ids[order] = np.concatenate(([0], np.cumsum(cut)))
                return ids
        span = float(np.ptp(x))
        density = len(x) / max(span * 1e3, 1e-9)           # points per mm of chainage
        ring_pitch_mm = float(np.clip(2000.0 / density, 3.0, 20.0))
    return np.floor((x - x.min()) / (ring_pitch_mm * 1e-3)).astype(np.int64)


def _order(cloud: CloudData, ids: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """Point order (rings by mean chainage, then scan order within a ring; None: the file's
    order is that already) and ring boundaries."""
    n_ids = int(ids.max()) + 1
    counts = np.bincount(ids, minlength=n_ids).astype(np.float64)
    present = counts > 0
    mean_x = np.bincount(ids, weights=cloud.xyz[:, 0], minlength=n_ids) / np.maximum(counts, 1)
    rank = np.empty(n_ids, dtype=np.int64)
    rank[np.argsort(np.where(present, mean_x, np.inf), kind="stable")] = np.arange(n_ids)
    r = ids if (rank == np.arange(n_ids)).all() else rank[ids]
    sizes = np.bincount(r, minlength=int(present.sum()))[: int(present.sum())]
    bounds = np.concatenate(([0], np.cumsum(sizes)))
    if cloud.t is None and (np.diff(r) >= 0).all() and _scan_ordered(cloud.xyz, r, bounds):
        # already in ring order and, within each ring, in the order a spinning scanner writes
        # (angle monotonic but for one wrap): keep it, it is the scan order
        return None, bounds
    if cloud.t is not None:
        within = cloud.t
    else:
        cy = np.bincount(ids, weights=cloud.xyz[:, 1], minlength=n_ids) / np.maximum(counts, 1)
        cz = np.bincount(ids, weights=cloud.xyz[:, 2], minlength=n_ids) / np.maximum(counts, 1)
        within = np.arctan2(-(cloud.xyz[:, 1] - cy[ids]), cloud.xyz[:, 2] - cz[ids])
    # one float sort key: ring rank, then the position within the ring scaled into [0, 1)
    lo, hi = float(np.min(within)), float(np.max(within))
    key = r + (within - lo) / ((hi - lo) * (1.0 + 1e-9) + 1e-300)
    order = np.argsort(key, kind="stable")
    if len(order) and (np.diff(order) == 1).all():  # sorted already (e.g. by t): slices suffice
        return None, bounds
    return order, bounds


def _scan_ordered(xyz: np.ndarray, r: np.ndarray, bounds: np.ndarray) -> bool:
    """Whether points run around each ring in one direction (at most two wraps a ring), judged
    on up to 64 rings spread over the cloud."""
    n_all = len(bounds) - 1
    pick = np.unique(np.linspace(0, n_all - 1, min(64, n_all)).astype(np.int64))
    idx = np.concatenate([np.arange(bounds[k], bounds[k + 1]) for k in pick])
    sizes = np.diff(bounds)[pick]
    xyz, r = xyz[idx], np.repeat(np.arange(len(pick)), sizes)
    bounds = np.concatenate(([0], np.cumsum(sizes)))
    n_rings = len(bounds) - 1
    counts = np.diff(bounds)
    cy = np.add.reduceat(xyz[:, 1], bounds[:-1]) / counts
    cz = np.add.reduceat(xyz[:, 2], bounds[:-1]) / counts
    ang = np.arctan2(xyz[:, 1] - np.repeat(cy, counts), xyz[:, 2] - np.repeat(cz, counts))
    d = np.diff(ang)
    same = r[1:] == r[:-1]
    d = (d + np.pi) % (2 * np.pi) - np.pi
    forward = (d[same] > 0).sum()
    backward = (d[same] < 0).sum()
    steps = same.sum()
    jumps = (np.abs(np.diff(ang))[same] > np.pi).sum()
    return bool(steps == 0 or (min(forward, backward) <= 0.01 * steps and jumps <= 2 * n_rings))


def batches(cloud: CloudData, order: np.ndarray | None, bounds: np.ndarray, chunk: int = CHUNK_RINGS
            ) -> Iterator[list[PointBatch]]:
    """The cloud as PointBatch messages, a chunk of rings at a time (memory stays a chunk).

    The point tables are packed directly in POINT_LAYOUT (the schema's fixed column order and
    dtypes, the bytes `PointTable.from_columns` would produce), one gather per chunk: per ring
    there is then only a slice and a join, not six conversions and a layout check."""
    n_rings = len(bounds) - 1
    sizes = np.diff(bounds)
    if n_rings and int(sizes.max()) > MAX_RING_POINTS:
        k = int(np.argmax(sizes > MAX_RING_POINTS))
        raise InputError(f"{cloud.path}: ring {k} has {int(sizes[k])} points (at most {MAX_RING_POINTS}); "
                         "give a ring column or a smaller ring pitch")
    in_order = order is None
    index_bytes = np.arange(int(sizes.max()) if n_rings else 0, dtype=np.uint16).tobytes()
    zero_bytes = bytes(5 * (int(sizes.max()) if n_rings else 0))   # flags (u1) and motion_m (f4)
    for c0 in range(0, n_rings, chunk):
        c1 = min(c0 + chunk, n_rings)
        a, b = int(bounds[c0]), int(bounds[c1])
        # the chunk's points in ring order: a view when the file is in that order already
        idx = slice(a, b) if in_order else order[a:b]
        xyz = np.ascontiguousarray(cloud.xyz[idx], dtype=np.float64)
        light = (np.ascontiguousarray(cloud.light[idx], dtype=np.float32) if cloud.light is not None
                 else np.zeros(b - a, dtype=np.float32))
        rel = bounds[c0:c1 + 1] - a
        counts = np.diff(rel)
        # sensor origin = the ring's centroid (a constant-rate scan's middle), all rings at once
        origin = np.add.reduceat(xyz, rel[:-1], axis=0) / counts[:, None]
        if cloud.t is not None:
            t = np.maximum(np.asarray(cloud.t[idx], dtype=np.float64), 0.0)
            stamps = (np.maximum.reduceat(t, rel[:-1]) * 1e9).astype(np.int64)
            point_stamps = (t * 1e9).astype(np.int64)
        else:
            stamps = (np.arange(c0, c1, dtype=np.int64) + 1) * 1_000_000
            point_stamps = np.repeat(stamps, counts)
        out = []
        for j in range(c1 - c0):
            k = c0 + j
            p, q, m = int(rel[j]), int(rel[j + 1]), int(counts[j])
            data = b"".join((xyz[p:q].tobytes(), point_stamps[p:q].tobytes(), index_bytes[:2 * m],
                             light[p:q].tobytes(), zero_bytes[:5 * m]))
            out.append(PointBatch.model_construct(
                schema_name=PointBatch.SCHEMA, schema_version=1, stamp_ns=int(stamps[j]), seq=0, frame_id="ccs1",
                scan_id=0, ring_id=k, pass_index=0, pass_kind="outbound", side="left",
                pass_end=(k == n_rings - 1),
                points=PointTable.model_construct(layout=POINT_LAYOUT, rows=m, data=data),
                sensor_origin_m=(float(origin[j, 0]), float(origin[j, 1]), float(origin[j, 2])),
                sensor_rpy_rad=(0.0, 0.0, 0.0)))
        yield out


def analyse_cloud(cloud: CloudData, segmenter_settings: dict, classifier_settings: dict,
                  progress: Progress | None = None, keep_points: bool = False,
                  ring_pitch_mm: float | None = None, jobs: int = 1) -> AnalysisResult:
    """Run the segmenter and classifier cores over a cloud; returns the report and the per-ring
    table (and the per-point results, for `pipescan report`). With `jobs` > 1 the classifier's
    blocks are evaluated by `jobs` - 1 worker threads beside this one (the same report)."""
    from pipescan.runtime import make_core

    nominal = float(segmenter_settings.get("nominal_diameter_mm", 609.6))
    check_cloud(cloud, nominal)
    # offline there is no robot waiting for verdicts: longer blocks re-read less context
    classifier_settings = {"block_m": 2.0, **classifier_settings}
    if jobs > 1:
        from .parallel import BlockThreads

        with BlockThreads(classifier_settings, jobs - 1) as pool:
            return _analyse(cloud, segmenter_settings, classifier_settings, progress, keep_points, ring_pitch_mm,
                            pool)
    return _analyse(cloud, segmenter_settings, classifier_settings, progress, keep_points, ring_pitch_mm, None)


def _analyse(cloud: CloudData, segmenter_settings: dict, classifier_settings: dict, progress: Progress | None,
             keep_points: bool, ring_pitch_mm: float | None, pool) -> AnalysisResult:
    from pipescan.runtime import make_core

    nominal = float(segmenter_settings.get("nominal_diameter_mm", 609.6))
    seg = make_core("segmenter", segmenter_settings)
    cls = make_core("defect_classifier", classifier_settings)
    cls.block_runner = pool  # type: ignore[attr-defined]
    ids = ring_ids(cloud, ring_pitch_mm)
    order, bounds = _order(cloud, ids)
    del ids  # a ring number a point: not needed past the order
    table = RingStats()
    defect_msgs = []
    kept: dict[str, list[np.ndarray]] = {k: [] for k in ("xyz", "chainage_m", "orientation_deg", "deviation_mm",
                                                         "label", "ring")}
    done = 0
    rings_ok = 0
    rings_total = 0
    for chunk in batches(cloud, order, bounds):
        segs: list[RingSegmentation] = seg.segment_many(chunk)  # type: ignore[attr-defined]
        rings_total += len(segs)
        rings_ok += sum(1 for r in segs if r.inliers > 0)
        if rings_total >= 64 and rings_ok == 0:
            raise InputError(f"{cloud.path}: not a pipe: none of the first {rings_total} rings fits a circle of "
                             f"the nominal diameter {nominal:g} mm (+-{100 * seg.settings.radius_tolerance:.0f} %)")
        for stream, msg in cls.process_many(segs):  # type: ignore[attr-defined]
            if stream == "analysis/defects":
                defect_msgs.append(msg)
        if pool is None:
            table.add(segs, getattr(cls, "last_coefficients", None))
        else:  # the classifier fits the rings' backgrounds with their blocks, in the workers
            table.add(segs, later=True)
        if keep_points:
            for r in segs:
                pts = r.points
                kept["xyz"].append(pts["xyz_m"])
                kept["chainage_m"].append(pts["chainage_m"])
                kept["orientation_deg"].append(pts["orientation_deg"])
                kept["deviation_mm"].append(pts["deviation_mm"])
                kept["label"].append(pts["label"])
                kept["ring"].append(np.full(pts.rows, r.ring_id, dtype=np.int32))
        done += sum(b.points.rows for b in chunk)
        if progress is not None:
            progress(done, len(cloud))
    for stream, msg in cls.on_finish():
        if stream == "analysis/defects":
            defect_msgs.append(msg)
    if pool is not None:
        table.fill(cls.ring_coefficients)  # type: ignore[attr-defined]
    if rings_ok < 0.5 * rings_total:
        raise InputError(f"{cloud.path}: not a pipe: only {rings_ok} of {rings_total} rings fit a circle of the "
                         f"nominal diameter {nominal:g} mm")
    defects: list[DefectRecord] = latest_defects(defect_msgs)
    cs = classifier_settings
    from pathlib import Path

    report = build_report(Path(cloud.path).name, table, defects, nominal, cs.get("wall_mm"), cs.get("smys_mpa"), cs.get("maop_mpa"))
    points = {k: np.concatenate(v) for k, v in kept.items()} if keep_points and kept["xyz"] else None
    return AnalysisResult(report=report, table=table, rings_ok=rings_ok, rings=rings_total, points=points,
                          defects_all=defect_msgs)
