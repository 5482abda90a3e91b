"""Pure core of the defect classifier: Table 1 rules on the segmented rings, sizing, integrity
assessment, defect revisions and rescan zones.

Streaming. Rings arrive one by one per pass. The classifier evaluates the wall in blocks of
chainage (`block_m`), each with `context_m` of rings on both sides so that a feature across a
block boundary is seen whole; a block is evaluated as soon as the robot is `context_m` past it
in its direction of travel, and the rest of a pass at its last ring (`pass_end`), so every pass
end gets its verdict at once. A rescan pass is evaluated at its end.

Rules (pipescan.analysis.rules), in order of precedence when they claim the same points:
- perforation (3): points whose light is above the running dark baseline by L_lA (and by
  `light_sigmas` of its noise), clustered with the Z rule and located by the laser coordinates;
- deformation (6): internal outliers (eq. 20) clustered with the paper's Z = 30 mm rule; a
  cluster whose size (depth, length or width) exceeds Table 1's 20 mm; dent depth % and the
  49 CFR 195.452 tier follow;
- weld failure (2): a ring-wide radius change that returns within `weld_max_length_mm` (eq. 13);
- manufacturing defect (5): the ring centre leaves the axis line and returns within Table 1's
  10-100 mm (eq. 13);
- crack (4): outward returns deeper than the noise forming a narrow groove 10-30 mm long;
- corrosion (1): metal loss found statistically: residuals of the wall (after each ring's low
  harmonics, refitted without the candidate patch so the patch does not hide in its own
  background) averaged over windows of 15-50 mm; a window whose mean is `corrosion_z` standard
  errors above zero is loss. Sized as the mean residual of the patch's core. The paper's
  consecutive-difference rule (eq. 12) is available beside it (`corrosion_rule`).
Isolated internal and outward returns are deleted, not reported.

A finding that matches a known defect (same type, overlapping extent, e.g. the same weld seen by
the outbound and the return pass) becomes a new revision of it. Findings below
`confirm_confidence` are candidates and get a rescan zone; after a rescan pass over its zone, a
candidate that was not found again is retracted.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Protocol

import numpy as np

from pipescan.analysis import integrity
from pipescan.analysis.axis import PipeFrame
from pipescan.analysis.rules import (Finding, WallGrid, circular_mean_deg, circular_span_deg,
                                     connected_clusters, neighbour_pairs, eq12_flags, harmonic_background,
                                     label_wrapped, principal_extent, ring_harmonics,
                                     series_excursions)
from pipescan.errors import RejectedMessage
from pipescan.runtime import Emit, ServiceCore
from schemas import (DEFECT_CODES, LABEL_INLIER, LABEL_OUTER_OUTLIER, LABEL_POSSIBLE_DEFECT, LABEL_UNRELIABLE,
                     B31GAssessment, Defect, DefectRecord, Message, RescanRequests, RescanZone,
                     RingSegmentation)

from .config import DefectClassifierSettings


@dataclass
class RingRecord:
    ring_id: int
    stamp_ns: int
    chainage_m: float
    ok: bool
    radius_mm: float
    radius_sigma_mm: float
    sigma_mm: float
    coverage_deg: float
    offset_mm: np.ndarray       # (2,) centre offset from the axis line, (y', z')
    ch_m: np.ndarray
    orient_deg: np.ndarray
    dev_mm: np.ndarray
    label: np.ndarray
    light_excess: np.ndarray    # light minus the dark baseline
    light_threshold: float
    xyz: np.ndarray
    res0: np.ndarray            # deviation minus the ring's low harmonics (first background)
    coef0: np.ndarray = field(default_factory=lambda: np.zeros(5))  # those harmonics, mm
    centre_m: np.ndarray = field(default_factory=lambda: np.zeros(3))    # fitted centre, CCS1
    noise_mm: float = 0.0       # noise about the ring's wall shape (sigma_mm holds its ovality too)
    axis_dir: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    fitted: bool = False        # res0, coef0 and noise_mm are those of the fitted background


@dataclass
class PassState:
    pass_index: int
    kind: str
    side: str = "left"
    rings: list[RingRecord] = field(default_factory=list)
    direction: int = 0
    first_ch: float | None = None
    next_edge: float | None = None   # start of the next block to evaluate, in travel direction
    accepted_from: float | None = None
    zones: int = 0
    ch_min: float = np.inf
    ch_max: float = -np.inf


@dataclass
class Tracked:
    defect_id: str
    revision: int
    status: str
    finding: Finding
    record: DefectRecord
    passes: set[int] = field(default_factory=set)
    zone_ids: set[str] = field(default_factory=set)
    matched_in_pass: set[int] = field(default_factory=set)


@dataclass
class ZoneRecord:
    zone: RescanZone
    defect_ids: set[str]


@dataclass
class BlockResult:
    """The rules on one block, evaluated without knowing what earlier blocks found.

    The rules read the classifier's state in one place only: a single-ring event at the edge of a
    shifted section found earlier (`known_sections`) is that section's edge ring, not a weld.
    `probes` lists (chainage_m, margin_m) of the single-ring events that such a section would
    have claimed; when none of the sections known at merge time covers a probe, the result is
    the one a sequential evaluation gives."""

    findings: list[Finding]
    undecided: list[Finding]
    probes: list[tuple[float, float]] = field(default_factory=list)
    coefficients: dict[int, np.ndarray] = field(default_factory=dict)  # the rings' fitted backgrounds


def evaluate_block(core: "Core", rings: list["RingRecord"]) -> BlockResult:
    """What a block runner does with a block: fit the backgrounds of its rings that have none yet,
    then apply the rules, not knowing what earlier blocks found."""
    coefficients = core.fit_backgrounds(rings)
    res = core.analyse_block(rings, ())
    res.coefficients = coefficients
    return res


class BlockJob(Protocol):
    def ready(self) -> bool: ...

    def result(self) -> BlockResult: ...


class BlockRunner(Protocol):
    """Evaluates blocks elsewhere (the offline analysis's worker threads, pipescan/analysis/parallel.py)."""

    def submit(self, rings: list["RingRecord"]) -> BlockJob: ...


class _DoneJob:
    def __init__(self, result: BlockResult) -> None:
        self._result = result

    def ready(self) -> bool:
        return True

    def result(self) -> BlockResult:
        return self._result


@dataclass
class _PendingBlock:
    st: "PassState"
    rings: list["RingRecord"]
    job: BlockJob
    acc_lo: float
    acc_hi: float
    stamp: int
    ring_id: int


def _median(x: np.ndarray) -> float:
    k = len(x) // 2
    part = np.partition(x, k)
    return float(part[k]) if len(x) % 2 else 0.5 * float(part[k - 1] + part[k:].min())


class Core(ServiceCore):
    settings: DefectClassifierSettings

    def __init__(self, settings: DefectClassifierSettings) -> None:
        super().__init__(settings)
        s = settings
        self.r_nom_mm = s.nominal_diameter_mm / 2.0
        self.circ_mm = np.pi * s.nominal_diameter_mm
        self.n_cols = max(8, int(round(self.circ_mm / s.corrosion_cell_mm)))
        self.passes: dict[int, PassState] = {}
        self.tracked: list[Tracked] = []
        self.zones: dict[str, ZoneRecord] = {}
        self.next_defect = 1
        self.next_zone = 1
        # running dark baseline per half: ambient light depends on where the mirror looks, so the
        # half a pass faces has its own level (a rescan of the left half after the return pass
        # over the right would otherwise find every point of its first rings "lit")
        self._light_medians: dict[str, list[float]] = {}
        self._light_mads: dict[str, list[float]] = {}
        self.rings_seen = 0
        self.last_coefficients: dict[int, np.ndarray] = {}
        # None: every block is evaluated here, when it is due (the live service). Otherwise the
        # blocks go to the runner and their findings are published in block order as they come
        # back (`pipescan analyze --jobs`), which gives the same defects, revisions and ids
        self.block_runner: BlockRunner | None = None
        self._pending: list[_PendingBlock] = []
        self.blocks_reevaluated = 0
        # with a runner the rings' backgrounds are fitted with their blocks (elsewhere); those of
        # rings that no block took are fitted here at the pass end. Their coefficients by ring id:
        self.ring_coefficients: dict[int, np.ndarray] = {}
        self._unfitted: dict[int, RingRecord] = {}

    # -- input -----------------------------------------------------------------------------------
    def _records(self, messages: list[RingSegmentation]) -> list[RingRecord]:
        """Ring records of consecutive rings; the low-harmonic background of every ring is fitted
        in one vectorised call (with a block runner: later, with the block)."""
        recs = self._plain_records(messages)
        if self.block_runner is None:
            self.last_coefficients = self.fit_backgrounds(recs)
        else:
            self.last_coefficients = {}
            self._unfitted.update((id(r), r) for r in recs if r.ok and len(r.dev_mm))
        return recs

    def _plain_records(self, messages: list[RingSegmentation]) -> list[RingRecord]:
        """Ring records without their background (the running light baseline is sequential)."""
        s = self.settings
        recs = []
        frames: dict[tuple[float, float, float], PipeFrame] = {}
        for m in messages:
            # the table's layout and size are validated with the message: columns agree in length
            pts = m.points
            n = pts.rows
            arrays = {"point_chainage_m": pts["chainage_m"], "orientation_deg": pts["orientation_deg"],
                      "deviation_mm": pts["deviation_mm"], "label": pts["label"], "light": pts["light"]}
            xyz = pts["xyz_m"]
            light = arrays["light"].astype(np.float64)
            if not np.isfinite(light).all():
                raise RejectedMessage("nan_light", "non-finite light values")
            # running dark baseline: median light of recent rings (a perforation touches few points)
            if n:
                med = _median(light)
                mad = _median(np.abs(light - med))
            medians = self._light_medians.setdefault(m.side, [])
            mads = self._light_mads.setdefault(m.side, [])
            if medians:
                base = _median(np.asarray(medians))
                noise = 1.4826 * _median(np.asarray(mads))
            else:
                base, noise = (med, 1.4826 * mad) if n else (0.0, 0.0)
            if n:
                medians.append(med)
                mads.append(mad)
                del medians[:-s.light_baseline_rings]
                del mads[:-s.light_baseline_rings]
            ok = m.radius_m > 0 and m.inliers > 0
            axis = np.asarray(m.axis_dir)
            frame = frames.get(m.axis_dir)
            if frame is None:  # the segmenter gives a run of rings one axis
                frame = frames[m.axis_dir] = PipeFrame.about(axis)
            d = np.asarray(m.centre_m) - np.asarray(m.axis_point_m)
            d = d - (d @ frame.axis) * frame.axis
            offset = np.array([d @ frame.y, d @ frame.z]) * 1e3
            dev = arrays["deviation_mm"].astype(np.float64)
            recs.append(RingRecord(
                ring_id=m.ring_id, stamp_ns=m.stamp_ns, chainage_m=m.chainage_m, ok=ok,
                radius_mm=m.radius_m * 1e3, radius_sigma_mm=m.radius_sigma_m * 1e3,
                sigma_mm=m.fit_rms_m * 1e3 / 0.98658, coverage_deg=m.coverage_deg, offset_mm=offset,
                ch_m=arrays["point_chainage_m"], orient_deg=arrays["orientation_deg"].astype(np.float64),
                dev_mm=dev, label=arrays["label"], light_excess=light - base,
                light_threshold=max(s.light_limit, s.light_sigmas * noise), xyz=xyz, res0=dev,
                centre_m=np.asarray(m.centre_m, dtype=np.float64), axis_dir=axis))
        return recs

    def fit_backgrounds(self, recs: list[RingRecord]) -> dict[int, np.ndarray]:
        """Fit the low-harmonic background of each ring with a fit that has none yet (res0, coef0,
        noise_mm); returns the coefficients by ring id. Every step is per ring (sums by ring, one
        5x5 solve a ring), so a ring gets the same background whichever rings it is fitted with."""
        s = self.settings
        fit = [r for r in recs if r.ok and len(r.dev_mm) and not r.fitted]
        if fit:
            counts = np.array([len(r.dev_mm) for r in fit])
            orient = np.concatenate([r.orient_deg for r in fit])
            dev = np.concatenate([r.dev_mm for r in fit])
            label = np.concatenate([r.label for r in fit])
            sig = np.repeat([max(r.sigma_mm, 1e-3) for r in fit], counts)
            w = ((label == LABEL_INLIER) | (label == LABEL_OUTER_OUTLIER)) & np.isfinite(dev) & (np.abs(dev) <= 2.5 * sig)
            # five smooth coefficients a ring: an even stride of at most `harmonic_fit_points`
            # points fits them as well as all points do
            stride = np.maximum(1, counts // s.harmonic_fit_points)
            pos = np.arange(len(dev)) - np.repeat(np.cumsum(counts) - counts, counts)
            sub = np.flatnonzero(pos % np.repeat(stride, counts) == 0)
            sub_counts = np.bincount(np.repeat(np.arange(len(fit)), counts)[sub], minlength=len(fit))
            phi = np.radians(orient)
            trig = (np.cos(phi), np.sin(phi))
            coef = ring_harmonics(orient[sub], np.where(np.isfinite(dev[sub]), dev[sub], 0.0), w[sub],
                                  np.concatenate(([0], np.cumsum(sub_counts)[:-1])), trig=(trig[0][sub], trig[1][sub]))
            res = dev - harmonic_background(orient, coef, counts, trig=trig)
            # the noise about the wall's shape (the circle's RMS also holds the ovality, which is
            # shape, not noise): RMS of the background residuals of the fit points, whose 2.5
            # sigma cut shrinks a normal's spread to 0.958 of it
            ring_sub = np.repeat(np.arange(len(fit)), sub_counts)
            sub_starts = np.concatenate(([0], np.cumsum(sub_counts)[:-1]))

            def noise_of(weights: np.ndarray) -> np.ndarray:
                r_sub = np.where(weights, res[sub], 0.0)
                n_sub = np.maximum(np.bincount(ring_sub, weights=weights.astype(np.float64), minlength=len(fit)), 1.0)
                return np.sqrt(np.bincount(ring_sub, weights=r_sub * r_sub, minlength=len(fit)) / n_sub)

            noise = noise_of(w[sub]) / 0.958
            # once more without the points far from the first background (a patch, a dent's
            # shoulders, a hole's rim): a feature must not leave its image in the ring's
            # harmonics, opposite and across from it
            w2 = w[sub] & (np.abs(res[sub]) <= 3.0 * np.repeat(np.maximum(noise, 1e-3), sub_counts))
            coef = ring_harmonics(orient[sub], np.where(np.isfinite(dev[sub]), dev[sub], 0.0), w2, sub_starts,
                                  trig=(trig[0][sub], trig[1][sub]))
            res = dev - harmonic_background(orient, coef, counts, trig=trig)
            w3 = w2 & (np.abs(res[sub]) <= 3.0 * np.repeat(np.maximum(noise, 1e-3), sub_counts))
            noise = noise_of(w3) / 0.9866
            for r, part, c, nz in zip(fit, np.split(res, np.cumsum(counts)[:-1]), coef, noise):
                r.res0 = part
                r.coef0 = c
                r.noise_mm = float(min(nz, r.sigma_mm)) if nz > 0 else r.sigma_mm
                r.fitted = True
            # the rings' low harmonics, for a caller that also wants ovality (pipescan analyze)
            return {r.ring_id: c for r, c in zip(fit, coef)}
        return {}

    def on_message(self, stream: str, message: Message) -> Iterable[Emit]:
        if not isinstance(message, RingSegmentation):
            return ()
        return self.process_many([message])

    def process_many(self, messages: list[RingSegmentation]) -> list[Emit]:
        """Consecutive rings, as if they arrived one by one (the offline analysis feeds chunks)."""
        out: list[Emit] = []
        for message, rec in zip(messages, self._records(messages)):
            self.rings_seen += 1
            st = self.passes.get(message.pass_index)
            if st is None:
                st = self.passes[message.pass_index] = PassState(message.pass_index, message.pass_kind, message.side)
            st.rings.append(rec)
            st.ch_min = min(st.ch_min, rec.chainage_m)
            st.ch_max = max(st.ch_max, rec.chainage_m)
            zones: list[RescanZone] = []
            if st.kind != "rescan":
                self._advance(st, rec.chainage_m, message.stamp_ns, out, zones, final=False)
            if message.pass_end:
                self._advance(st, rec.chainage_m, message.stamp_ns, out, zones, final=True)
                self._collect(out, wait=True)
                if st.kind == "rescan":
                    self._retract_unconfirmed(st, message.stamp_ns, out)
                del self.passes[message.pass_index]
            out.append(("analysis/rescan", RescanRequests(stamp_ns=message.stamp_ns, ring_id=message.ring_id,
                                                          pass_index=message.pass_index,
                                                          pass_end=message.pass_end, zones=zones)))
            if self._pending:
                self._collect(out, wait=False)
        return out

    def on_finish(self) -> Iterable[Emit]:
        out: list[Emit] = []
        for st in list(self.passes.values()):  # input ended mid-pass: evaluate what there is
            if st.rings:
                zones: list[RescanZone] = []
                self._advance(st, st.rings[-1].chainage_m, st.rings[-1].stamp_ns, out, zones, final=True)
        self._collect(out, wait=True)
        self.passes.clear()
        return out

    # -- blocks ------------------------------------------------------------------------------------
    def _advance(self, st: PassState, front: float, stamp: int, out: list[Emit], zones: list[RescanZone],
                 final: bool) -> None:
        s = self.settings
        if st.first_ch is None:
            st.first_ch = front
        if st.direction == 0:
            if abs(front - st.first_ch) >= min(0.05, s.block_m / 4) or final:
                st.direction = 1 if (front >= st.first_ch or st.kind == "rescan") else -1
                if st.kind == "rescan":
                    st.direction = 1
                st.next_edge = st.first_ch - st.direction * 1e-6
            else:
                return
        if final and st.kind == "rescan":
            # one evaluation of the whole rescanned stretch, in blocks from its low end
            st.direction = 1
            st.next_edge = st.ch_min - 1e-6
        sign = st.direction
        while True:
            edge = st.next_edge
            far = edge + sign * s.block_m
            if not final and sign * (front - far) < s.context_m:
                break
            lo, hi = (edge, far) if sign > 0 else (far, edge)
            last = final and sign * (far - (st.ch_max if sign > 0 else st.ch_min)) >= 0
            acc_lo = -np.inf if (st.accepted_from is None and sign > 0) or (last and sign < 0) else lo
            acc_hi = np.inf if (st.accepted_from is None and sign < 0) or (last and sign > 0) else hi
            self._evaluate_block(st, lo - s.context_m, hi + s.context_m, acc_lo, acc_hi, stamp, out, zones, last)
            st.accepted_from = edge
            st.next_edge = far
            # rings behind the evaluated block's context are no longer needed
            keep_from = far - sign * 2 * s.context_m
            st.rings = [r for r in st.rings if sign * (r.chainage_m - keep_from) >= 0]
            if last or (final and not st.rings):
                break

    def _evaluate_block(self, st: PassState, lo: float, hi: float, acc_lo: float, acc_hi: float, stamp: int,
                        out: list[Emit], zones: list[RescanZone], last: bool = False) -> None:
        rings = [r for r in st.rings if lo <= r.chainage_m <= hi]
        if len(rings) < 3:
            return
        if self.block_runner is None:
            findings, undecided = self.analyse(rings)
            self._accept(st, findings, undecided, acc_lo, acc_hi, stamp, out, zones)
            return
        for r in rings:
            self._unfitted.pop(id(r), None)
        # the last block of a pass: nothing else is left to do here, evaluate it here meanwhile
        job = _DoneJob(evaluate_block(self, rings)) if last else self.block_runner.submit(rings)
        self._pending.append(_PendingBlock(st, rings, job, acc_lo, acc_hi, stamp, st.rings[-1].ring_id))

    def _collect(self, out: list[Emit], wait: bool) -> None:
        """Publish the findings of the blocks sent to the runner, in block order: those that are
        back (all of them when `wait`). A block is evaluated again here, knowing what the earlier
        blocks found, in the rare case that this knowledge could change its result."""
        while self._pending and (wait or self._pending[0].job.ready()):
            p = self._pending.pop(0)
            res = p.job.result()
            self.ring_coefficients.update(res.coefficients)
            known = self._known_sections()
            if any(g.ch_lo_m - m <= ch <= g.ch_hi_m + m for ch, m in res.probes for g in known):
                self.blocks_reevaluated += 1
                self.fit_backgrounds(p.rings)  # the same backgrounds as the runner's
                res = self.analyse_block(p.rings, known)
            zones: list[RescanZone] = []
            self._accept(p.st, res.findings, res.undecided, p.acc_lo, p.acc_hi, p.stamp, out, zones)
            if zones:
                out.append(("analysis/rescan", RescanRequests(stamp_ns=p.stamp, ring_id=p.ring_id,
                                                              pass_index=p.st.pass_index, pass_end=False,
                                                              zones=zones)))
        if wait and self._unfitted:  # rings no block took (a run too short for one)
            self.ring_coefficients.update(self.fit_backgrounds(list(self._unfitted.values())))
            self._unfitted.clear()

    def _accept(self, st: PassState, findings: list[Finding], undecided: list[Finding], acc_lo: float,
                acc_hi: float, stamp: int, out: list[Emit], zones: list[RescanZone]) -> None:
        for f in findings:
            if acc_lo <= f.chainage_m < acc_hi:
                self._publish(st, f, stamp, out, zones)
        for f in undecided:
            if acc_lo <= f.chainage_m < acc_hi:
                self._zone(st, f, f.detected_by, set(), zones)

    # -- the rules on one block -----------------------------------------------------------------------
    def _known_sections(self) -> list[Finding]:
        """Shifted sections (manufacturing defects of several rings) found so far."""
        return [t.finding for t in self.tracked if t.status != "retracted"
                and t.finding.type == "manufacturing_defect" and t.finding.extra.get("rings", 1) >= 2]

    def analyse(self, rings: list[RingRecord]) -> tuple[list[Finding], list[Finding]]:
        """Findings and undecidable zones of a run of rings of one pass."""
        res = self.analyse_block(rings, self._known_sections())
        return res.findings, res.undecided

    def analyse_block(self, rings: list[RingRecord], known_sections: list[Finding] | tuple = ()) -> BlockResult:
        """`analyse` given the sections found before (reads no other state of the classifier)."""
        s = self.settings
        probes: list[tuple[float, float]] = []
        rings = sorted(rings, key=lambda r: r.chainage_m)
        counts = np.array([len(r.dev_mm) for r in rings])
        nonempty = counts > 0
        rings = [r for r, ne in zip(rings, nonempty) if ne]
        counts = counts[nonempty]
        if len(rings) < 3:
            return BlockResult([], [])
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        ring_of = np.repeat(np.arange(len(rings)), counts)
        self._row_starts = np.concatenate((starts, [int(counts.sum())]))
        self._row_start_ch = np.array([r.chainage_m for r in rings])
        ch = np.concatenate([r.ch_m for r in rings])
        orient = np.concatenate([r.orient_deg for r in rings])
        dev = np.concatenate([r.dev_mm for r in rings])
        label = np.concatenate([r.label for r in rings])
        light_ex = np.concatenate([r.light_excess for r in rings])
        light_thr = np.repeat(np.array([r.light_threshold for r in rings]), counts)
        ring_ch = np.array([r.chainage_m for r in rings])
        ring_ok = np.array([r.ok for r in rings])
        sig = np.array([r.noise_mm if r.noise_mm > 0 else r.sigma_mm for r in rings])
        sigma = float(np.median(sig[ring_ok])) if ring_ok.any() else 0.5
        arc = np.radians(orient) * self.r_nom_mm
        ch_mm = np.where(np.isfinite(ch), ch, 0.0) * 1e3
        pitch = float(np.median(np.diff(ring_ch))) * 1e3 if len(rings) > 1 else 5.0
        pitch = max(abs(pitch), 0.1)
        findings: list[Finding] = []
        undecided: list[Finding] = []
        claimed = np.zeros(len(dev), dtype=bool)
        valid = np.isfinite(dev) & np.isfinite(ch)

        # -- perforation: light channel, located by the laser coordinates -------------------------
        # points the assembler flagged (motion, invalid) have no trustworthy position, so they
        # cannot locate a hole however bright they are
        lit = valid & (label != LABEL_UNRELIABLE) & (light_ex > light_thr)
        if lit.any():
            idx = np.flatnonzero(lit)
            n_cl, lab = connected_clusters(self._plane(ch_mm[idx], arc[idx]), s.z_neighbour_mm, self._period())
            for c in range(n_cl):
                members = idx[lab == c]
                f = self._patch_finding("perforation", members, ch, orient, dev, arc, ch_mm,
                                        depth=s.wall_mm or 0.0, by="light_LlA")
                # located where the light is strongest: the light-weighted centroid of the points
                weight = light_ex[members] - light_thr[members] + 1e-9
                f.chainage_m = float((ch[members] * weight).sum() / weight.sum())
                f.orientation_deg = circular_mean_deg(orient[members], weight)
                excess = float(np.median(light_ex[members] / light_thr[members]))
                f.confidence = float(np.clip(0.4 + 0.3 * (len(members) - 1) + 0.2 * (excess - 1), 0.0, 1.0))
                if len(members) >= s.perforation_min_points:
                    findings.append(f)
                else:
                    f.detected_by = "single light spike"
                    undecided.append(f)
                claimed[members] = True
                # outward points around the hole are claimed too (their returns are from beyond)
                c_arc = np.radians(circular_mean_deg(orient[members])) * self.r_nom_mm
                reach = s.z_neighbour_mm + 0.5 * max(float(np.ptp(ch_mm[members])), f.width_mm)
                outward_near = np.flatnonzero(valid & (dev > 0) & (np.abs(ch_mm - ch_mm[members].mean()) <= reach))
                d_arc = np.abs((arc[outward_near] - c_arc + self.circ_mm / 2) % self.circ_mm - self.circ_mm / 2)
                outward_near = outward_near[d_arc <= reach]
                if len(outward_near):
                    near = self._near(ch_mm[outward_near], arc[outward_near], ch_mm[members], arc[members],
                                      s.z_neighbour_mm / 2)
                    claimed[outward_near[near]] = True

        # -- deformation: internal outliers, the paper's Z rule in 3-D -------------------------------
        inward = valid & (label == LABEL_POSSIBLE_DEFECT) & ~claimed
        if inward.any():
            idx = np.flatnonzero(inward)
            # the coordinates of these points only, ring by ring (not the block's, to index them)
            cut = np.searchsorted(idx, self._row_starts)
            xyz_in = np.concatenate([r.xyz[idx[cut[k]:cut[k + 1]] - starts[k]] for k, r in enumerate(rings)])
            n_cl, lab = connected_clusters(xyz_in, s.z_neighbour_mm * 1e-3)
            sizes = np.bincount(lab, minlength=n_cl)
            for c in np.flatnonzero(sizes >= min(s.rescan_min_inward_points, s.deformation_min_points)):
                members = idx[lab == c]
                deepest = np.sort(dev[members])[:3]
                depth = float(deepest.mean())
                f = self._patch_finding("deformation", members, ch, orient, dev, arc, ch_mm, depth=depth,
                                        by="Z_neighbour_rule")
                # a deformation is a surface: it fills its footprint with inward points, where
                # scattered spurious returns that the Z rule chained together do not
                if self._fill(f, members, ch, orient, valid) < s.deformation_min_fill:
                    continue
                if not self._coherent_surface(members, ring_of, dev, depth, sigma):
                    continue
                size = max(abs(depth), f.length_mm, f.width_mm)
                # a shallow inward band seen by one ring only is undecided (the edge of a weld
                # bead, a transient): the denser rescan tells; a deep one is an obstacle
                one_ring = len(np.unique(ring_of[members])) == 1 and len(rings) > 1
                if one_ring and abs(depth) < s.deformation_min_size_mm:
                    if len(members) >= s.rescan_min_inward_points:
                        f.detected_by = "inward cluster in one ring"
                        undecided.append(f)
                    continue
                if f.width_mm > 0.5 * self.circ_mm:
                    continue  # ring-wide: eq. 13's business, not a deformation
                if len(members) >= s.deformation_min_points and size > s.deformation_min_size_mm:
                    snr = abs(depth) / max(sigma, 1e-3)
                    f.confidence = float(np.clip(0.5 + 0.1 * len(members) / s.deformation_min_points
                                                 + 0.02 * snr, 0.0, 1.0))
                    findings.append(f)
                    claimed[members] = True
                elif len(members) >= s.rescan_min_inward_points:
                    f.detected_by = "inward cluster below Table 1 size"
                    undecided.append(f)


        # -- weld failure and manufacturing defect: the ring series (eq. 13) ---------------------------
        ring_wide = self._ring_series(rings, ring_ch, ring_ok, pitch, counts, known_sections, probes)
        local = [f for f in findings if f.type in ("deformation", "perforation")]
        margin = 1.5 * pitch * 1e-3

        def overlaps(f: Finding, others: list[Finding]) -> bool:
            return any(g.ch_lo_m - margin <= f.ch_hi_m and f.ch_lo_m <= g.ch_hi_m + margin for g in others)

        kept: list[Finding] = []
        # welds first: a shifted centre at a kept weld is the weld's edge rings, not a section
        for f in sorted(ring_wide, key=lambda g: g.type != "weld_failure"):
            if overlaps(f, local):
                # a dent or a hole pulls the circles of the rings through it: the local finding
                # explains their change
                f.detected_by += " at a local defect"
                undecided.append(f)
                continue
            if f.extra.get("rings", 2) < 2 and f.extra.get("sigmas", 0.0) < 2.0 * s.series_sigmas:
                # one ring, not far beyond the threshold: a rescan with denser rings tells
                f.detected_by += " in one ring"
                undecided.append(f)
                continue
            if f.type == "manufacturing_defect" and overlaps(f, [g for g in kept if g.type == "weld_failure"]):
                continue
            kept.append(f)
        ring_wide = kept
        findings += ring_wide
        # rings at a ring-wide change hold points of both sides of its edge (the scanner's axial
        # noise): their circle is a compromise and their residuals are not wall features
        transition = np.zeros(len(rings), dtype=bool)
        for f in ring_wide:
            transition |= (ring_ch >= f.ch_lo_m - margin) & (ring_ch <= f.ch_hi_m + margin)
        if transition.any():
            claimed |= transition[ring_of]

        # -- crack: narrow outward grooves -----------------------------------------------------------
        out_thr = max(s.crack_min_depth_mm, s.crack_sigmas * sigma)
        crack_max_depth = s.wall_mm if s.wall_mm else s.crack_max_depth_mm
        # against the ring's wall shape (its low harmonics), not the circle: on a half arc of an
        # oval section the circle leaves the arc's ends out by the ovality
        wres = np.concatenate([r.res0 for r in rings])
        arc_ends = (self._arc_ends(orient, ring_of, starts, counts, s.corrosion_edge_trim_mm)
                    if (np.array([r.coverage_deg for r in rings]) < 350.0).any() else np.zeros(len(dev), dtype=bool))
        outward = (valid & (label == LABEL_OUTER_OUTLIER) & (wres > out_thr) & (dev < s.outward_max_mm) & ~claimed
                   & ~arc_ends)
        cracks: list[tuple[Finding, np.ndarray]] = []
        deep_loss: list[tuple[Finding, np.ndarray]] = []
        if outward.any():
            idx = np.flatnonzero(outward)
            link = max(s.crack_link_mm, 1.5 * pitch)
            # linked in (chainage, arc, depth): a groove's points have similar depths, scattered
            # multipath returns do not
            coords = np.column_stack((self._plane(ch_mm[idx], arc[idx]), wres[idx] * s.crack_depth_scale))
            n_cl, lab = connected_clusters(coords, link, self._period(3))
            lo_len = s.crack_length_mm[0] * (1 - s.crack_length_tolerance)
            hi_len = s.crack_length_mm[1] * (1 + s.crack_length_tolerance)
            sizes = np.bincount(lab, minlength=n_cl)
            for c in np.flatnonzero(sizes >= s.crack_min_points):
                members = idx[lab == c]
                d_sorted = np.sort(wres[members])
                median = float(np.median(d_sorted))
                if d_sorted[-1] - d_sorted[0] > 0.4 * median + 4.0 * sigma:
                    continue  # incoherent depths: spurious returns
                if median > crack_max_depth:
                    continue  # deeper than a groove in the wall can be: returns from beyond it
                length, width, _ = principal_extent(ch_mm[members], self._unwrap(arc[members]))
                length += pitch / 2
                width += s.corrosion_cell_mm / 5
                depth = float(d_sorted[-2:].mean())
                f = self._patch_finding("crack", members, ch, orient, dev, arc, ch_mm, depth=depth, by="groove")
                f.length_mm, f.width_mm = length, width
                # a groove is continuous: the rings that cross its extent see it
                rings_hit = np.unique(ring_of[members])
                crossing = np.count_nonzero((ring_ch >= ch[members].min() - 1e-6) & (ring_ch <= ch[members].max() + 1e-6))
                continuous = len(rings_hit) >= s.crack_continuity * max(crossing, 1)
                if (width <= s.crack_max_width_mm and lo_len <= length <= hi_len and length >= 2 * width
                        and continuous):
                    snr = median / max(sigma, 1e-3)
                    f.confidence = float(np.clip(0.2 + 0.08 * len(members) + 0.02 * snr, 0.0, 1.0))
                    cracks.append((f, members))
                elif width > s.crack_max_width_mm and len(members) >= 2 * s.crack_min_points \
                        and self._fill(f, members, ch, orient, valid) >= s.deformation_min_fill:
                    f.type, f.detected_by = "corrosion", "deep_metal_loss"
                    f.confidence = 0.6
                    deep_loss.append((f, members))
                elif len(members) >= 2 * s.crack_min_points:
                    f.detected_by = "outward cluster of undecided shape"
                    undecided.append(f)

        # -- corrosion ----------------------------------------------------------------------------------
        eligible = valid & ((label == LABEL_INLIER) | (label == LABEL_OUTER_OUTLIER)) & ~claimed
        eligible &= wres <= s.corrosion_depth_mm[1] + 4.0 * sigma
        for _, members in cracks + deep_loss:
            eligible[members] = False
        corr: list[Finding] = []
        # around a dent or a hole the wall bends or the returns come from beyond it: its
        # surroundings are neither corrosion nor a background to fit corrosion against
        exclusion = np.zeros(len(dev), dtype=bool)
        for f in findings:
            if f.type in ("deformation", "perforation"):
                exclusion |= self._footprint(f, ch, orient, margin_mm=max(20.0, 0.5 * max(f.length_mm, f.width_mm)))
        eligible &= ~exclusion
        # the ends of a partial ring's arc are where its circle and its harmonics are least
        # constrained: no corrosion is called from them
        eligible &= ~arc_ends
        if s.corrosion_rule in ("statistical", "both"):
            corr += self._corrosion_statistical(rings, ring_of, starts, ch, orient, dev, eligible, sigma, pitch,
                                                exclusion, wres)
        if s.corrosion_rule in ("eq12", "both"):
            corr += self._corrosion_eq12(ring_of, ch, orient, dev, arc, ch_mm, eligible)
        # a crack inside a broad patch of loss is part of the corrosion; a small "patch" around a
        # crack is the crack's own footprint
        for f, members in cracks:
            host = [c for c in corr if c.ch_lo_m <= f.chainage_m <= c.ch_hi_m and self._in_arc(f.orientation_deg, c)]
            if host and host[0].length_mm * host[0].width_mm > 4.0 * max(f.length_mm * f.width_mm, 1.0):
                continue
            for h in host:
                corr.remove(h)
            findings.append(f)
        undecided += [f for f in corr if f.extra.get("undecided")]
        findings += [f for f, _ in deep_loss] + [f for f in corr if not f.extra.get("undecided")]
        return BlockResult(findings, undecided, probes)

    # -- rule helpers ----------------------------------------------------------------------------------
    def _plane(self, ch_mm: np.ndarray, arc_mm: np.ndarray) -> np.ndarray:
        """(chainage, arc) coordinates; the arc is periodic with `_period`."""
        return np.column_stack((ch_mm - ch_mm.min(), arc_mm % self.circ_mm))

    def _period(self, dims: int = 2) -> np.ndarray:
        return np.array([0.0, self.circ_mm] + [0.0] * (dims - 2))

    def _unwrap(self, arc_mm: np.ndarray) -> np.ndarray:
        centre = np.radians(circular_mean_deg(np.degrees(arc_mm / self.r_nom_mm))) * self.r_nom_mm
        return (arc_mm - centre + self.circ_mm / 2) % self.circ_mm - self.circ_mm / 2

    def _near(self, ch_mm: np.ndarray, arc_mm: np.ndarray, ch_ref: np.ndarray, arc_ref: np.ndarray,
              radius: float) -> np.ndarray:
        """Points within `radius` (chainage, arc; the arc periodic) of any of a few reference points."""
        out = np.zeros(len(ch_mm), dtype=bool)
        cand = np.flatnonzero((ch_mm >= ch_ref.min() - radius) & (ch_mm <= ch_ref.max() + radius))
        if len(ch_ref) > 256:  # the reference set only has to cover its extent: thin it
            keep = np.linspace(0, len(ch_ref) - 1, 256).astype(np.int64)
            ch_ref, arc_ref = ch_ref[keep], arc_ref[keep]
        step = max(1, 2_000_000 // max(len(ch_ref), 1))
        for k in range(0, len(cand), step):
            c = cand[k:k + step]
            dc = ch_mm[c][:, None] - ch_ref[None, :]
            da = np.abs(arc_mm[c][:, None] - arc_ref[None, :]) % self.circ_mm
            da = np.minimum(da, self.circ_mm - da)
            out[c] = ((dc * dc + da * da) <= radius * radius).any(axis=1)
        return out

    def _arc_ends(self, orient: np.ndarray, ring_of: np.ndarray, starts: np.ndarray, counts: np.ndarray,
                  trim_mm: float) -> np.ndarray:
        """Points within `trim_mm` of either end of their ring's arc, for rings that do not close."""
        if trim_mm <= 0 or len(orient) == 0:
            return np.zeros(len(orient), dtype=bool)
        a = np.radians(orient)
        n_rows = len(starts)
        mean = np.arctan2(np.bincount(ring_of, weights=np.sin(a), minlength=n_rows),
                          np.bincount(ring_of, weights=np.cos(a), minlength=n_rows))
        rel = (a - mean[ring_of] + np.pi) % (2 * np.pi) - np.pi
        lo = np.minimum.reduceat(rel, starts)
        hi = np.maximum.reduceat(rel, starts)
        open_ring = (hi - lo) < np.radians(350.0)
        trim = trim_mm / self.r_nom_mm
        near = (rel - lo[ring_of] < trim) | (hi[ring_of] - rel < trim)
        return near & open_ring[ring_of]

    def _footprint(self, f: Finding, ch: np.ndarray, orient: np.ndarray, margin_mm: float) -> np.ndarray:
        """Points within a finding's extent grown by a margin (only the rows that can hold them
        are looked at: points are in the chainage order of their rings)."""
        m = margin_mm * 1e-3
        out = np.zeros(len(ch), dtype=bool)
        lo = int(np.searchsorted(self._row_start_ch, f.ch_lo_m - m - 0.01, side="left"))
        hi = int(np.searchsorted(self._row_start_ch, f.ch_hi_m + m + 0.01, side="right"))
        a, b = self._row_starts[max(lo - 1, 0)], self._row_starts[min(hi + 1, len(self._row_starts) - 1)]
        c = ch[a:b]
        inside = (c >= f.ch_lo_m - m) & (c <= f.ch_hi_m + m)
        if not f.ring_wide:
            grow = np.degrees(margin_mm / self.r_nom_mm)
            span = ((f.or_hi_deg - f.or_lo_deg) % 360.0) + 2 * grow
            if span < 360.0:
                inside &= ((orient[a:b] - (f.or_lo_deg - grow)) % 360.0) <= span
        out[a:b] = inside
        return out

    def _fill(self, f: Finding, members: np.ndarray, ch: np.ndarray, orient: np.ndarray, valid: np.ndarray) -> float:
        """Fraction of the valid points inside a finding's footprint that belong to it."""
        # points are in chainage order of their rings: a bisection bounds the rows to look at
        lo = int(np.searchsorted(self._row_start_ch, f.ch_lo_m - 0.01, side="left"))
        hi = int(np.searchsorted(self._row_start_ch, f.ch_hi_m + 0.01, side="right"))
        a, b = self._row_starts[max(lo - 1, 0)], self._row_starts[min(hi + 1, len(self._row_starts) - 1)]
        c, o, v = ch[a:b], orient[a:b], valid[a:b]
        inside = v & (c >= f.ch_lo_m) & (c <= f.ch_hi_m)
        span = (f.or_hi_deg - f.or_lo_deg) % 360.0
        inside &= (o - f.or_lo_deg) % 360.0 <= span
        return len(members) / max(int(inside.sum()), 1)

    @staticmethod
    def _coherent_surface(members: np.ndarray, ring_of: np.ndarray, dev: np.ndarray, depth: float,
                          sigma: float) -> bool:
        """A dent or obstacle is a surface: within a ring its points are neighbours in scan order
        and their depths change little from one to the next. Scattered returns that the Z rule
        chained together jump by random depths."""
        m = np.sort(members)
        adjacent = (np.diff(m) <= 2) & (ring_of[m[1:]] == ring_of[m[:-1]])
        if adjacent.sum() < 2:
            return False
        steps = np.abs(np.diff(dev[m]))[adjacent]
        return float(np.median(steps)) <= 0.3 * abs(depth) + 3.0 * sigma

    def _in_arc(self, deg: float, f: Finding) -> bool:
        if f.ring_wide:
            return True
        span = (f.or_hi_deg - f.or_lo_deg) % 360.0
        return (deg - f.or_lo_deg) % 360.0 <= span

    def _patch_finding(self, kind: str, members: np.ndarray, ch: np.ndarray, orient: np.ndarray, dev: np.ndarray,
                       arc: np.ndarray, ch_mm: np.ndarray, depth: float, by: str) -> Finding:
        o_lo, o_hi, o_w = circular_span_deg(orient[members])
        c_lo, c_hi = float(ch[members].min()), float(ch[members].max())
        return Finding(type=kind, chainage_m=float(ch[members].mean()),
                       orientation_deg=circular_mean_deg(orient[members]), depth_mm=float(depth),
                       length_mm=(c_hi - c_lo) * 1e3, width_mm=np.radians(o_w) * self.r_nom_mm,
                       points=int(len(members)), confidence=0.5, detected_by=by, ch_lo_m=c_lo, ch_hi_m=c_hi,
                       or_lo_deg=o_lo, or_hi_deg=o_hi)

    def _ring_series(self, rings: list[RingRecord], ring_ch: np.ndarray, ring_ok: np.ndarray, pitch: float,
                     counts: np.ndarray, known_sections: list[Finding] | tuple,
                     probes: list[tuple[float, float]]) -> list[Finding]:
        s = self.settings
        out: list[Finding] = []
        ch_mm = ring_ch * 1e3
        # the circles as fitted: ovality is the same along the pipe, so it does not make an
        # excursion, and a harmonic correction would add its own noise on a half arc; a dent or
        # a hole that pulls a ring's circle is handled by the caller (the finding explains it)
        radius = np.array([r.radius_mm for r in rings])
        cov = np.array([r.coverage_deg for r in rings])
        good = ring_ok & (cov >= 60.0)
        for ex in series_excursions(ch_mm, radius, good, s.ring_baseline_mm, s.weld_max_length_mm / 2 + pitch,
                                    s.weld_min_step_mm, s.series_sigmas, s.weld_max_length_mm, pitch_mm=pitch):
            rows = ex.rows
            width = self.circ_mm * float(np.median(cov[rows])) / 360.0
            out.append(Finding(type="weld_failure", chainage_m=float(ring_ch[rows].mean()), orientation_deg=0.0,
                               depth_mm=float(ex.value), length_mm=ex.length_mm, width_mm=width,
                               points=int(counts[rows].sum()),
                               confidence=float(np.clip(0.4 + 0.06 * ex.peak_sigmas, 0.0, 1.0)),
                               detected_by="eq13_diameter_returns", ch_lo_m=float(ring_ch[rows].min()),
                               ch_hi_m=float(ring_ch[rows].max()), ring_wide=True,
                               extra={"rings": int(len(rows)), "sigmas": ex.peak_sigmas, "row0": int(rows[0])}))
        # ring centres in one frame for the block: the running median of eq. 13's baseline
        # follows a tilted or drifting axis by itself (exactly, for a linear trend), so the
        # centres need no axis line, whose own fit a shifted section could bend
        u = np.mean([r.axis_dir for r in rings], axis=0)
        frame = PipeFrame.about(u)
        centres = np.array([r.centre_m for r in rings])
        offsets = np.column_stack((centres @ frame.y, centres @ frame.z)) * 1e3
        lo_len, hi_len = s.mfg_length_mm
        for ex in series_excursions(ch_mm, offsets, good, s.ring_baseline_mm, hi_len / 2 + pitch, s.mfg_min_shift_mm,
                                    s.series_sigmas, hi_len * 1.5, min_length_mm=lo_len * 0.5, pitch_mm=pitch):
            rows = ex.rows
            shift = np.asarray(ex.value)
            orientation = float(np.degrees(np.arctan2(-shift[0], shift[1])) % 360.0)
            out.append(Finding(type="manufacturing_defect", chainage_m=float(ring_ch[rows].mean()),
                               orientation_deg=orientation, depth_mm=float(np.hypot(*shift)),
                               length_mm=ex.length_mm, width_mm=self.circ_mm * float(np.median(cov[rows])) / 360.0,
                               points=int(counts[rows].sum()),
                               confidence=float(np.clip(0.4 + 0.06 * ex.peak_sigmas, 0.0, 1.0)),
                               detected_by="eq13_centre_shift", ch_lo_m=float(ring_ch[rows].min()),
                               ch_hi_m=float(ring_ch[rows].max()), ring_wide=True,
                               extra={"shift_mm": [float(shift[0]), float(shift[1])], "rings": int(len(rows)),
                                      "sigmas": ex.peak_sigmas, "row0": int(rows[0])}))
        return self._one_ring_events(rings, out, good, cov, pitch, frame, offsets, radius, known_sections, probes)

    def _one_ring_events(self, rings: list[RingRecord], found: list[Finding], good: np.ndarray, cov: np.ndarray,
                         pitch: float, frame: PipeFrame, offsets: np.ndarray, radius: np.ndarray,
                         known_sections: list[Finding] | tuple, probes: list[tuple[float, float]]) -> list[Finding]:
        """Ring-wide excursions of a single ring that covers only part of the circumference.

        On a partial arc a ring's radius and the centre's component along the arc's bisector are
        nearly the same unknown, and a ring's points also span its own pitch along the pipe (the
        robot moves while it scans), so a 10 mm weld bead fills only part of one ring: the fit
        answers with a radius change, a centre shift, or both, in either direction. What is
        measured without that ambiguity is the wall's displacement: the ring's points against
        the baseline circle of the rings around it. One event per ring, then:
        - at the edge of a centre shift of several rings, it is that section's edge ring;
        - otherwise it is a weld whose depth is the largest displacement along the ring
          (negative for an inward bead), located where that displacement is."""
        s = self.settings
        margin = 1.5 * pitch * 1e-3
        single = [f for f in found if f.extra.get("rings", 2) == 1 and cov[self._row_of(rings, f)] < 300.0]
        if not single:
            return found
        sections = [f for f in found if f.type == "manufacturing_defect" and f.extra.get("rings", 1) >= 2]
        out = [f for f in found if f not in single]
        ring_ch = np.array([r.chainage_m for r in rings])
        by_row: dict[int, list[Finding]] = {}
        for f in single:
            by_row.setdefault(self._row_of(rings, f), []).append(f)
        for row, group in sorted(by_row.items()):
            ch_k = float(ring_ch[row])
            if any(g.ch_lo_m - margin <= ch_k <= g.ch_hi_m + margin for g in sections):
                continue  # the edge ring of a shifted section
            # a section found earlier (another block, the other pass) has edge rings here too
            if any(g.ch_lo_m - margin <= ch_k <= g.ch_hi_m + margin for g in known_sections):
                continue
            probes.append((ch_k, margin))
            # baseline circle: the good rings within the series baseline, not the ring's neighbours
            near = good & (np.abs(ring_ch - ch_k) * 1e3 <= s.ring_baseline_mm) & (np.abs(ring_ch - ch_k) > 1.5 * margin)
            if near.sum() < 3:
                continue
            c0 = np.median(offsets[near], axis=0)
            r0 = float(np.median(radius[near]))
            r = rings[row]
            wall = np.isin(r.label, (LABEL_INLIER, LABEL_OUTER_OUTLIER, LABEL_POSSIBLE_DEFECT)) & np.isfinite(r.ch_m)
            if wall.sum() < 8:
                continue
            xyz = r.xyz[wall]
            yz = np.column_stack((xyz @ frame.y, xyz @ frame.z)) * 1e3
            disp = np.hypot(yz[:, 0] - c0[0], yz[:, 1] - c0[1]) - r0
            # along the ring (scan order = along its arc and its chainage): a running median over
            # a sixth of the ring smooths the noise, not a bead that fills a third of it
            k = max(5, int(len(disp)) // 6) | 1
            pad = np.pad(disp, k // 2, mode="edge")
            smooth = np.median(np.lib.stride_tricks.sliding_window_view(pad, k), axis=1)
            at = int(np.argmax(np.abs(smooth)))
            peak = float(smooth[at])
            if abs(peak) < s.weld_min_step_mm:
                continue
            sel = slice(max(0, at - k // 2), at + k // 2 + 1)
            ch_peak = float(np.median(r.ch_m[wall][sel]))
            sigmas = max(g.extra.get("sigmas", 0.0) for g in group)
            out.append(Finding(type="weld_failure", chainage_m=ch_peak, orientation_deg=0.0, depth_mm=peak,
                               length_mm=pitch, width_mm=self.circ_mm * float(cov[row]) / 360.0,
                               points=int(wall.sum()), confidence=float(np.clip(0.4 + 0.06 * sigmas, 0.0, 1.0)),
                               detected_by="eq13_wall_displacement", ch_lo_m=ch_k, ch_hi_m=ch_k, ring_wide=True,
                               extra={"rings": 1, "sigmas": sigmas}))
        return sorted(out, key=lambda f: f.chainage_m)

    @staticmethod
    def _row_of(rings: list[RingRecord], f: Finding) -> int:
        return int(f.extra["row0"])

    def _corrosion_statistical(self, rings: list[RingRecord], ring_of: np.ndarray, starts: np.ndarray,
                               ch: np.ndarray, orient: np.ndarray, dev: np.ndarray, eligible: np.ndarray,
                               sigma: float, pitch: float, exclusion: np.ndarray | None = None,
                               res0: np.ndarray | None = None) -> list[Finding]:
        s = self.settings
        n_rows, n_cols = len(rings), self.n_cols
        cols = (np.floor(orient * (n_cols / 360.0)).astype(np.int64)) % n_cols
        # residuals against each ring's low harmonics, fitted when the ring arrived (the caller's
        # concatenation when it has one; `res` is replaced below, never written into)
        res = res0 if res0 is not None else np.concatenate([r.res0 for r in rings])
        windows = [(max(1, int(round(wm / pitch))) | 1, max(1, int(round(wm / s.corrosion_cell_mm))) | 1)
                   for wm in s.corrosion_windows_mm]
        cells = ring_of * n_cols + cols  # the grid cell of every point, for every grid below
        mask, _, _ = self._corrosion_mask(WallGrid.build(ring_of, cols, res, eligible, n_rows, n_cols, cells),
                                          windows, sigma)
        if not mask.any():
            return []
        # refit the touched rings' background without the candidate cells (dilated), so that a
        # patch does not hide in its own background, then test again
        dil = np.zeros_like(mask)
        grow = max(2, windows[0][1])
        for dc in range(-grow, grow + 1):
            dil |= np.roll(mask, dc, axis=1)
        if n_rows > 2:
            dil = dil | np.roll(dil, 1, axis=0) | np.roll(dil, -1, axis=0)
        touched_rows = dil.any(axis=1)
        if exclusion is not None and exclusion.any():
            touched_rows |= np.bincount(ring_of[exclusion], minlength=n_rows) > 0
        touched = np.flatnonzero(touched_rows)
        counts = np.diff(np.concatenate((starts, [len(dev)])))
        sel = np.concatenate([np.arange(starts[k], starts[k] + counts[k]) for k in touched])
        masked = dil[ring_of[sel], cols[sel]]
        if exclusion is not None:
            masked |= exclusion[sel]
        # against the first background's residual, not the raw deviation: the wall's own shape
        # (ovality) is not an outlier of the refit
        w2 = eligible[sel] & ~masked & (np.abs(res[sel]) <= 3.0 * sigma)
        sub_counts = counts[touched]
        sub_starts = np.concatenate(([0], np.cumsum(sub_counts)[:-1]))
        ok_rows = np.add.reduceat(w2.astype(np.int64), sub_starts) >= 8
        coef = ring_harmonics(orient[sel], np.where(np.isfinite(dev[sel]), dev[sel], 0.0), w2, sub_starts)
        refit = dev[sel] - harmonic_background(orient[sel], coef, sub_counts)
        keep_rows = np.repeat(ok_rows, sub_counts)
        res = res.copy()
        res[sel[keep_rows]] = refit[keep_rows]
        grid = WallGrid.build(ring_of, cols, res, eligible, n_rows, n_cols, cells)
        mask, zmax, boxes = self._corrosion_mask(grid, windows, sigma)
        count, labels = label_wrapped(mask)
        if count == 0:
            return []
        # Sizing is cross-validated: the core of a patch (where the smoothed residual is near its
        # peak) is chosen on one half of the points and its depth measured on the other half,
        # and the other way round; choosing and measuring on the same points would pick cells
        # whose noise happens to be positive and overstate the depth of shallow patches.
        half = (np.arange(len(res)) & 1).astype(bool)
        grids = (WallGrid.build(ring_of, cols, res, eligible & ~half, n_rows, n_cols, cells),
                 WallGrid.build(ring_of, cols, res, eligible & half, n_rows, n_cols, cells))
        fields = []  # per scale: (mean of half 0, mean of half 1, count of all, window length, width)
        for (kr, kc), (_, n_all) in zip(windows, boxes):
            means = []
            for g in grids:
                sw, nw = g.box(kr, kc)
                with np.errstate(invalid="ignore", divide="ignore"):
                    means.append(np.where(nw > 0, sw / nw, 0.0))
            fields.append((means[0], means[1], n_all, kr * pitch, kc * s.corrosion_cell_mm))
        fine = 0.5 * (fields[0][0] + fields[0][1])
        row_ch = np.array([r.chainage_m for r in rings])
        out = []
        for k in range(1, count + 1):
            comp = labels == k
            rr0, cc0 = np.nonzero(comp)
            if len(rr0) == 0:
                continue
            comp_len = (row_ch[rr0].max() - row_ch[rr0].min()) * 1e3 + pitch
            comp_wid = np.radians(circular_span_deg((cc0 + 0.5) * 360.0 / n_cols)[2]) * self.r_nom_mm + s.corrosion_cell_mm
            # the smoothest scale that still fits inside the patch: the least noise to choose on
            chosen = fields[0]
            for f_scale in fields[1:]:
                if f_scale[3] <= 0.6 * comp_len and f_scale[4] <= 0.6 * comp_wid:
                    chosen = f_scale
            depths, cores = [], []
            for pick, measure in ((0, 1), (1, 0)):
                field = chosen[pick]
                vals = field[comp & (chosen[2] > 0)]
                if len(vals) == 0:
                    continue
                core_k = comp & (field >= 0.75 * float(np.percentile(vals, 90)))
                n_m = float(grids[measure].n[core_k].sum())
                if n_m >= 1:
                    depths.append(float(grids[measure].s[core_k].sum() / n_m))
                    cores.append(core_k)
            if not depths:
                continue
            depth = float(np.mean(depths))
            core = cores[0] | cores[-1]
            n_core = float(grid.n[core].sum())
            if depth < s.corrosion_report_min_mm:
                continue
            extent = comp & (fine >= 0.5 * depth)
            rr, cc = np.nonzero(extent if extent.any() else comp)
            ch_lo, ch_hi = float(row_ch[rr].min()), float(row_ch[rr].max())
            col_deg = (cc + 0.5) * 360.0 / n_cols
            o_lo, o_hi, o_w = circular_span_deg(col_deg)
            weights = grid.s[core].clip(min=0) + 1e-9
            cr, ccc = np.nonzero(core)
            z_peak = float(zmax[comp].max())
            f = Finding(
                type="corrosion", chainage_m=float((row_ch[cr] * weights).sum() / weights.sum()),
                orientation_deg=circular_mean_deg((ccc + 0.5) * 360.0 / n_cols, weights), depth_mm=depth,
                length_mm=(ch_hi - ch_lo) * 1e3 + pitch, width_mm=np.radians(o_w) * self.r_nom_mm + s.corrosion_cell_mm,
                points=int(grid.n[comp].sum()),
                confidence=float(np.clip(z_peak / (2.0 * s.corrosion_z), 0.0, 1.0)),
                detected_by="statistical", ch_lo_m=ch_lo, ch_hi_m=ch_hi, or_lo_deg=o_lo, or_hi_deg=o_hi,
                extra={"z": z_peak})
            if depth > 1.25 * s.corrosion_depth_mm[1] and f.points < s.corrosion_deep_min_points:
                f.detected_by = "metal loss beyond Table 1 corrosion on few points"
                f.extra["undecided"] = True
            elif f.points < s.corrosion_min_points:
                f.detected_by = "statistical, too few points to size"
                f.extra["undecided"] = True
            out.append(f)
        return out

    def _corrosion_mask(self, grid: WallGrid, windows: list[tuple[int, int]], sigma: float
                        ) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """(cells found, largest z of each cell, the window sums of each window)"""
        s = self.settings
        mask = np.zeros(grid.s.shape, dtype=bool)
        zmax = np.zeros(grid.s.shape)
        boxes = []
        for kr, kc in windows:
            sw, nw = grid.box(kr, kc)
            boxes.append((sw, nw))
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = np.where(nw > 0, sw / nw, 0.0)
                z = np.where(nw > 0, sw / np.sqrt(np.maximum(nw, 1.0)) / max(sigma, 1e-3), 0.0)
            hit = (z >= s.corrosion_z) & (mean >= 0.5 * s.corrosion_report_min_mm) & (nw >= s.corrosion_min_window_points)
            mask |= hit
            zmax = np.maximum(zmax, z)
        return mask, zmax, boxes

    def _corrosion_eq12(self, ring_of: np.ndarray, ch: np.ndarray, orient: np.ndarray, dev: np.ndarray,
                        arc: np.ndarray, ch_mm: np.ndarray, eligible: np.ndarray) -> list[Finding]:
        s = self.settings
        flags = eq12_flags(dev, ring_of, eligible, *s.corrosion_depth_mm)
        idx = np.flatnonzero(flags)
        if len(idx) == 0:
            return []
        n_cl, lab = connected_clusters(self._plane(ch_mm[idx], arc[idx]), s.z_neighbour_mm, self._period())
        out = []
        for c in range(n_cl):
            members = idx[lab == c]
            if len(members) < 3:
                continue
            step = dev[members] - dev[np.minimum(members + 1, len(dev) - 1)]
            f = self._patch_finding("corrosion", members, ch, orient, dev, arc, ch_mm,
                                    depth=float(np.mean(step)), by="eq12")
            f.confidence = 0.5
            out.append(f)
        return out

    # -- defects, revisions, zones ---------------------------------------------------------------------
    def _match(self, f: Finding) -> Tracked | None:
        tol_m = 0.02
        tol_deg = np.degrees(30.0 / self.r_nom_mm)
        best, best_d = None, np.inf
        for t in self.tracked:
            if t.status == "retracted" or t.finding.type != f.type:
                continue
            g = t.finding
            if f.type == "perforation" and self._same_light_source(f, g):
                d = abs(f.chainage_m - g.chainage_m)
                if d < best_d:
                    best, best_d = t, d
                continue
            if f.ch_lo_m - tol_m > g.ch_hi_m or f.ch_hi_m + tol_m < g.ch_lo_m:
                continue
            if not (f.ring_wide or g.ring_wide):
                d_or = abs((f.orientation_deg - g.orientation_deg + 180.0) % 360.0 - 180.0)
                half = 0.5 * ((f.or_hi_deg - f.or_lo_deg) % 360.0 + (g.or_hi_deg - g.or_lo_deg) % 360.0)
                if d_or > half + tol_deg:
                    continue
            d = abs(f.chainage_m - g.chainage_m)
            if d < best_d:
                best, best_d = t, d
        return best

    def _same_light_source(self, f: Finding, g: Finding) -> bool:
        """Daylight through a hole reaches the sensor whenever the mirror looks in the hole's
        direction, so one hole lights a long streak of laser points on its half of the pipe
        (as long as the laser's look-ahead, in two arms mirrored about the sensor's plane); another
        pass or a rescan sees another piece of the same streak. Lit findings on the same half whose
        extents come within `light_streak_m` are one source."""
        tol = self.settings.light_streak_m
        if f.ch_lo_m - tol > g.ch_hi_m or f.ch_hi_m + tol < g.ch_lo_m:
            return False
        return (f.orientation_deg % 360.0 < 180.0) == (g.orientation_deg % 360.0 < 180.0)

    def _merge(self, g: Finding, f: Finding) -> Finding:
        n = g.points + f.points
        wg, wf = g.points / max(n, 1), f.points / max(n, 1)
        if f.type == "deformation":
            depth = min(g.depth_mm, f.depth_mm)
        else:
            depth = wg * g.depth_mm + wf * f.depth_mm
        if f.ring_wide:
            orientation = g.orientation_deg if f.type == "weld_failure" else circular_mean_deg(
                np.array([g.orientation_deg, f.orientation_deg]), np.array([wg, wf]))
            # a weld seen by both halves is as wide as both, and never wider than the circumference
            width = min(g.width_mm + f.width_mm, self.circ_mm) if f.type == "weld_failure" else max(g.width_mm, f.width_mm)
            or_lo, or_hi = 0.0, 0.0
        else:
            orientation = circular_mean_deg(np.array([g.orientation_deg, f.orientation_deg]), np.array([wg, wf]))
            or_lo, or_hi, w_deg = circular_span_deg(np.array([g.or_lo_deg, g.or_hi_deg, f.or_lo_deg, f.or_hi_deg]))
            width = max(g.width_mm, f.width_mm, min(np.radians(w_deg) * self.r_nom_mm, g.width_mm + f.width_mm))
        chainage = wg * g.chainage_m + wf * f.chainage_m
        if f.type == "perforation":
            # pieces of one light streak: the larger lit cluster places the hole; a smaller piece
            # (the far end of an arm, the mirrored arm) adds confidence, not position
            chainage, orientation = (g.chainage_m, g.orientation_deg) if g.points >= f.points else (f.chainage_m, f.orientation_deg)
        return Finding(type=f.type, chainage_m=chainage, orientation_deg=orientation,
                       depth_mm=depth, length_mm=max(g.length_mm, f.length_mm), width_mm=min(width, 1e9),
                       points=n, confidence=1.0 - (1.0 - g.confidence) * (1.0 - f.confidence),
                       detected_by=g.detected_by if g.detected_by == f.detected_by else f"{g.detected_by}+{f.detected_by}",
                       ch_lo_m=min(g.ch_lo_m, f.ch_lo_m), ch_hi_m=max(g.ch_hi_m, f.ch_hi_m),
                       or_lo_deg=or_lo, or_hi_deg=or_hi, ring_wide=f.ring_wide, extra={**g.extra, **f.extra})

    def _publish(self, st: PassState, f: Finding, stamp: int, out: list[Emit], zones: list[RescanZone]) -> None:
        s = self.settings
        t = self._match(f)
        if t is None:
            t = Tracked(defect_id=f"D{self.next_defect:05d}", revision=0, status="candidate", finding=f,
                        record=self._to_record(f, ""))
            self.next_defect += 1
            self.tracked.append(t)
        else:
            t.finding = self._merge(t.finding, f)
            t.revision += 1
        t.passes.add(st.pass_index)
        t.matched_in_pass.add(st.pass_index)
        t.status = "confirmed" if t.finding.confidence >= s.confirm_confidence else "candidate"
        t.record = self._to_record(t.finding, t.defect_id)
        out.append(("analysis/defects", Defect(stamp_ns=stamp, revision=t.revision, status=t.status, defect=t.record)))
        if t.status == "candidate" and not t.zone_ids and st.kind != "rescan":
            self._zone(st, t.finding, f"confirm {f.type}", {t.defect_id}, zones, t)
        if f.type == "weld_failure":
            self._revisit_dents(f, stamp, out)

    def _revisit_dents(self, weld: Finding, stamp: int, out: list[Emit]) -> None:
        for t in self.tracked:
            if t.finding.type != "deformation" or t.status == "retracted":
                continue
            record = self._to_record(t.finding, t.defect_id)
            if record.cfr_195_452 != t.record.cfr_195_452:
                t.record = record
                t.revision += 1
                out.append(("analysis/defects", Defect(stamp_ns=stamp, revision=t.revision, status=t.status,
                                                       defect=record)))

    def _zone(self, st: PassState, f: Finding, reason: str, ids: set[str], zones: list[RescanZone],
              tracked: Tracked | None = None) -> None:
        s = self.settings
        if st.zones >= s.rescan_max_zones_per_pass:
            return
        margin_m = s.rescan_margin_mm * 1e-3
        margin_deg = np.degrees(s.rescan_margin_mm / self.r_nom_mm)
        if f.ring_wide:
            o_lo, o_hi = 0.0, 359.9
        else:
            o_lo = (f.or_lo_deg - margin_deg) % 360.0
            o_hi = (f.or_hi_deg + margin_deg) % 360.0
        if f.ring_wide:
            # a ring-wide feature was seen on the half this pass scanned: rescan that half (its
            # orientation says nothing about where it was seen)
            side = st.side
        else:
            side = "left" if 180.0 <= f.orientation_deg % 360.0 < 360.0 else "right"
        zone = RescanZone(zone_id=f"Z{self.next_zone:04d}", chainage_from_m=f.ch_lo_m - margin_m,
                          chainage_to_m=f.ch_hi_m + margin_m, orientation_from_deg=float(o_lo) % 360.0,
                          orientation_to_deg=float(o_hi) % 360.0, side=side, reason=reason)
        self.next_zone += 1
        st.zones += 1
        self.zones[zone.zone_id] = ZoneRecord(zone, set(ids))
        if tracked is not None:
            tracked.zone_ids.add(zone.zone_id)
        zones.append(zone)

    def _retract_unconfirmed(self, st: PassState, stamp: int, out: list[Emit]) -> None:
        """After a rescan pass: a candidate whose zone the pass covered but which was not found again
        is retracted."""
        lo, hi = st.ch_min, st.ch_max
        for t in self.tracked:
            if t.status != "candidate" or st.pass_index in t.matched_in_pass:
                continue
            covered = any(self.zones[z].zone.chainage_from_m >= lo - 0.01 and self.zones[z].zone.chainage_to_m <= hi + 0.01
                          for z in t.zone_ids if z in self.zones)
            if covered:
                t.status = "retracted"
                t.revision += 1
                out.append(("analysis/defects", Defect(stamp_ns=stamp, revision=t.revision, status="retracted",
                                                       defect=t.record)))

    def _to_record(self, f: Finding, defect_id: str) -> DefectRecord:
        s = self.settings
        pof = None
        b31g: list[B31GAssessment] = []
        dent_pct = None
        tier = None
        severity = "monitor"
        depth = float(f.depth_mm)
        if f.type == "corrosion":
            pof = integrity.pof_class(f.length_mm, f.width_mm, s.wall_mm)
            erf = None
            if s.wall_mm and s.smys_mpa and 0 <= depth < s.wall_mm:
                for fn in (integrity.b31g_original, integrity.b31g_modified):
                    r = fn(s.nominal_diameter_mm + 2 * s.wall_mm, s.wall_mm, s.smys_mpa, max(depth, 0.0),
                           f.length_mm, s.design_factor, s.maop_mpa)
                    b31g.append(B31GAssessment(method=r.method, failure_pressure_mpa=round(r.failure_pressure_mpa, 4),
                                               safe_pressure_mpa=round(r.safe_pressure_mpa, 4),
                                               erf=round(r.erf, 4) if r.erf is not None else 0.0))
                    if r.erf is not None:
                        erf = max(erf or 0.0, r.erf) if r.method == "B31G" else erf
            severity = integrity.metal_loss_severity(max(depth, 0.0), s.wall_mm, erf)
        elif f.type == "deformation":
            dent_pct = 100.0 * abs(depth) / s.nominal_diameter_mm
            at_weld = any(t.finding.type == "weld_failure" and t.status != "retracted"
                          and min(abs(t.finding.ch_lo_m - f.chainage_m), abs(t.finding.ch_hi_m - f.chainage_m))
                          <= s.dent_weld_proximity_mm * 1e-3 + 0.5 * f.length_mm * 1e-3
                          for t in self.tracked)
            tier = integrity.dent_tier(depth, f.orientation_deg, s.nominal_diameter_mm, at_weld)
            severity = integrity.dent_severity(tier)
        elif f.type == "perforation":
            severity = "immediate"
        elif f.type in ("crack", "weld_failure"):
            severity = "scheduled"
        return DefectRecord(
            code=DEFECT_CODES[f.type], type=f.type, chainage_m=round(f.chainage_m, 4),
            orientation_deg=round(f.orientation_deg % 360.0, 2) % 360.0, depth_mm=round(depth, 3),
            length_mm=round(max(f.length_mm, 0.0), 2), width_mm=round(max(f.width_mm, 0.0), 2),
            points=int(f.points), confidence=round(float(np.clip(f.confidence, 0.0, 1.0)), 3),
            defect_id=defect_id, detected_by=f.detected_by, severity=severity, pof_class=pof,
            dent_depth_pct=round(dent_pct, 3) if dent_pct is not None else None, cfr_195_452=tier, b31g=b31g)
