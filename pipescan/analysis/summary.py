"""From the analysis streams to the inspection report: the latest revision of each defect, the
pipe summary (measured diameter, ovality per API 5L and DNV/ISO) and the profile along the pipe.

Used by `pipescan analyze`, `pipescan report` on a recording, and available to the demo.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from schemas import (LABEL_INLIER, Defect, DefectRecord, InspectionReport, PipeProfile, PipeSummary,
                     RingSegmentation)

from .integrity import ovality_from_harmonic
from .rules import ring_harmonics

FULL_COVERAGE_DEG = 300.0
HALF_COVERAGE_DEG = 170.0
MAX_PROFILE_SAMPLES = 2000


def latest_defects(messages: Iterable[Defect]) -> list[DefectRecord]:
    """The latest revision of every defect id that is not retracted, in chainage order."""
    latest: dict[str, Defect] = {}
    for m in messages:
        key = m.defect.defect_id
        if key not in latest or m.revision >= latest[key].revision:
            latest[key] = m
    kept = [m.defect for m in latest.values() if m.status != "retracted"]
    return sorted(kept, key=lambda d: (d.chainage_m, d.defect_id))


@dataclass
class RingStats:
    """Per-ring results accumulated over a run (cheap: a few numbers per ring)."""

    chainage_m: list[float] = field(default_factory=list)
    diameter_mm: list[float] = field(default_factory=list)
    amp2_mm: list[float] = field(default_factory=list)
    coverage_deg: list[float] = field(default_factory=list)
    ok: list[bool] = field(default_factory=list)
    points: int = 0
    _later: dict[int, tuple[int, float]] = field(default_factory=dict)  # ring id -> (row, radius m)

    def add(self, rings: list[RingSegmentation], coefficients: dict[int, np.ndarray] | None = None,
            later: bool = False) -> None:
        """Fit each ring's low harmonics to its inlier deviations: the constant corrects the
        circle's diameter to the mean wall, the second harmonic is the ovality (odd harmonics
        cancel in a diameter). `coefficients` by ring id, when the classifier has fitted them;
        `later`: the classifier fits them later, `fill` gives them (the rings' ids are unique)."""
        if not rings:
            return
        if later:
            self.points += sum(r.points.rows for r in rings)
            for r in rings:
                ok = r.radius_m > 0 and r.inliers > 0
                if ok:
                    if r.ring_id in self._later:
                        raise ValueError(f"ring id {r.ring_id} twice in a table filled later")
                    self._later[r.ring_id] = (len(self.ok), r.radius_m)
                self.ok.append(ok)
                self.chainage_m.append(r.chainage_m)
                self.coverage_deg.append(r.coverage_deg)
                self.diameter_mm.append(float("nan"))
                self.amp2_mm.append(float("nan"))
            return
        counts = np.array([r.points.rows for r in rings])
        self.points += int(counts.sum())
        usable = [k for k, r in enumerate(rings) if r.points.rows and r.radius_m > 0]
        coef = np.zeros((len(rings), 5))
        if coefficients is not None:
            for k in usable:
                if rings[k].ring_id in coefficients:
                    coef[k] = coefficients[rings[k].ring_id]
            usable = [k for k in usable if rings[k].ring_id not in coefficients]
        if usable:
            orient = np.concatenate([rings[k].points["orientation_deg"] for k in usable]).astype(np.float64)
            dev = np.concatenate([rings[k].points["deviation_mm"] for k in usable]).astype(np.float64)
            label = np.concatenate([rings[k].points["label"] for k in usable])
            sub = counts[usable]
            # an even stride of at most ~1000 points per ring fits five coefficients well enough
            stride = np.repeat(np.maximum(1, sub // 1000), sub)
            pos = np.arange(len(dev)) - np.repeat(np.cumsum(sub) - sub, sub)
            w = (label == LABEL_INLIER) & np.isfinite(dev) & (pos % stride == 0)
            starts = np.concatenate(([0], np.cumsum(sub)[:-1]))
            coef[usable] = ring_harmonics(orient, np.where(np.isfinite(dev), dev, 0.0), w, starts)
        for k, r in enumerate(rings):
            ok = r.radius_m > 0 and r.inliers > 0
            self.ok.append(ok)
            self.chainage_m.append(r.chainage_m)
            self.coverage_deg.append(r.coverage_deg)
            self.diameter_mm.append(2.0 * (r.radius_m * 1e3 + coef[k, 0]) if ok else float("nan"))
            self.amp2_mm.append(float(np.hypot(coef[k, 3], coef[k, 4])) if ok else float("nan"))

    def fill(self, coefficients: dict[int, np.ndarray]) -> None:
        """The classifier's coefficients for the rings added `later` (each must have them)."""
        for ring_id, (row, radius_m) in self._later.items():
            c = coefficients[ring_id]
            self.diameter_mm[row] = 2.0 * (radius_m * 1e3 + c[0])
            self.amp2_mm[row] = float(np.hypot(c[3], c[4]))
        self._later.clear()

    def __len__(self) -> int:
        return len(self.ok)


def pipe_summary(table: RingStats, nominal_diameter_mm: float, wall_mm: float | None = None,
                 smys_mpa: float | None = None, maop_mpa: float | None = None) -> tuple[PipeSummary, PipeProfile | None]:
    ok = np.array(table.ok, dtype=bool)
    ch = np.array(table.chainage_m)
    diam = np.array(table.diameter_mm)
    amp2 = np.array(table.amp2_mm)
    cov = np.array(table.coverage_deg)
    measured = ovality = ovality_api = length = None
    profile = None
    if ok.any():
        full = ok & (cov >= FULL_COVERAGE_DEG)
        use = full if full.any() else ok & (cov >= HALF_COVERAGE_DEG)
        if not use.any():
            use = ok
        measured = round(float(np.median(diam[use])), 3)
        order = np.argsort(ch, kind="stable")
        length = round(float(ch[ok].max() - ch[ok].min()), 4)
        ov_ok = use & np.isfinite(amp2)
        if ov_ok.any():
            # worst section, from a running median of 5 rings so that one noisy ring is not "worst"
            idx = order[ov_ok[order]]
            dnv, api = np.array([ovality_from_harmonic(d / 2.0, a, nominal_diameter_mm)
                                 for d, a in zip(diam[idx], amp2[idx])]).T if len(idx) else (np.zeros(0), np.zeros(0))
            dnv_s = _running_median(dnv, 5)
            api_s = _running_median(api, 5)
            ovality = round(float(dnv_s.max()), 4)
            ovality_api = round(float(api_s.max()), 4)
        profile = _profile(ch[order], diam[order], amp2[order], cov[order], ok[order], use[order], nominal_diameter_mm)
    summary = PipeSummary(nominal_diameter_mm=nominal_diameter_mm, measured_diameter_mm=measured,
                          ovality_pct=ovality, ovality_api5l_pct=ovality_api, length_m=length,
                          points=int(table.points), rings=len(table), wall_mm=wall_mm, smys_mpa=smys_mpa,
                          maop_mpa=maop_mpa)
    return summary, profile


def _running_median(x: np.ndarray, k: int) -> np.ndarray:
    if len(x) < k:
        return x
    from numpy.lib.stride_tricks import sliding_window_view
    pad = k // 2
    padded = np.concatenate((np.full(pad, x[0]), x, np.full(pad, x[-1])))
    return np.median(sliding_window_view(padded, k), axis=1)


def _profile(ch: np.ndarray, diam: np.ndarray, amp2: np.ndarray, cov: np.ndarray, ok: np.ndarray,
             ovality_ok: np.ndarray, nominal_mm: float) -> PipeProfile:
    ch, diam, amp2, cov, ovality_ok = ch[ok], diam[ok], amp2[ok], cov[ok], ovality_ok[ok]
    ov = np.where(ovality_ok, 400.0 * amp2 / nominal_mm, np.nan)
    if len(ch) > MAX_PROFILE_SAMPLES:  # bin medians along the chainage
        edges = np.linspace(ch.min(), ch.max(), MAX_PROFILE_SAMPLES + 1)
        b = np.clip(np.searchsorted(edges, ch, side="right") - 1, 0, MAX_PROFILE_SAMPLES - 1)
        keep = np.unique(b)
        ch = np.array([np.median(ch[b == k]) for k in keep])
        diam_b = np.array([np.median(diam[b == k]) for k in keep])
        cov = np.array([np.median(cov[b == k]) for k in keep])
        ov = np.array([np.nanmedian(ov[b == k]) if np.isfinite(ov[b == k]).any() else np.nan for k in keep])
        diam = diam_b
    return PipeProfile(chainage_m=[round(float(v), 4) for v in ch], diameter_mm=[round(float(v), 3) for v in diam],
                       ovality_pct=[round(float(v), 4) if np.isfinite(v) else None for v in ov],
                       coverage_deg=[round(float(v), 1) for v in cov])


def build_report(source: str, table: RingStats, defects: list[DefectRecord], nominal_diameter_mm: float,
                 wall_mm: float | None = None, smys_mpa: float | None = None,
                 maop_mpa: float | None = None) -> InspectionReport:
    summary, profile = pipe_summary(table, nominal_diameter_mm, wall_mm, smys_mpa, maop_mpa)
    return InspectionReport(source=source, pipe=summary, defects=defects, profile=profile)


def report_json(report: InspectionReport) -> str:
    """The report as written to disk: stable key order and indentation, one trailing newline."""
    return report.model_dump_json(indent=2) + "\n"
