"""Blocks evaluated elsewhere (`Core.block_runner`, the offline analysis's worker processes) give
the defects, revisions, ids and zones of the sequential evaluation, also when a section found in
an earlier block changes a later block's result (that block is evaluated again)."""
from __future__ import annotations

import numpy as np
import pytest

from pipescan.analysis.rules import Finding
from services.defect_classifier.config import DefectClassifierSettings
from services.defect_classifier.core import BlockResult, Core, Tracked, _DoneJob, evaluate_block
from services.segmenter.config import SegmenterSettings
from services.segmenter.core import Core as Segmenter
from tests.analysis.synthetic import DefectSpec, PipeSpec, batches, generate

D_MM = 220.0


@pytest.fixture(scope="module")
def rings():
    # narrow welds on a half arc with sparse rings: one-ring events (the rules' only use of state)
    defects = [DefectSpec("weld_failure", float(x), 0.0, sign * 1.2, 4.0, 0.0)
               for x, sign in zip(np.arange(0.2, 1.9, 0.15), [1, -1] * 10)]
    defects += [DefectSpec("corrosion", 0.27, 10.0, 0.6, 60.0, 50.0),
                DefectSpec("deformation", 1.02, 350.0, -12.0, 60.0, 50.0),
                DefectSpec("perforation", 1.33, 20.0, 0.0, 0.0, 10.0, light=0.5)]
    cloud = generate(PipeSpec(diameter_mm=D_MM, length_m=2.0, noise_mm=0.3, coverage="upper", point_spacing_mm=3.0,
                              ring_pitch_mm=8.0, defects=tuple(defects)), 2)
    seg = Segmenter(SegmenterSettings(nominal_diameter_mm=D_MM))
    bs = batches(cloud)
    out = []
    for k in range(0, len(bs), 32):
        out += seg.segment_many(bs[k:k + 32])
    return out


class Speculative:
    """Evaluates each block at once without the classifier's state, as a worker process does;
    `spoil` (a chainage interval) returns a wrong result for the blocks with a probe in it, which
    must then be evaluated again."""

    def __init__(self, core: Core, spoil: tuple[float, float] | None = None) -> None:
        self.core = core
        self.spoil = spoil
        self.probes: list[tuple[float, float]] = []
        self.jobs = 0

    def submit(self, block_rings):
        self.jobs += 1
        res = evaluate_block(self.core, block_rings)
        self.probes += res.probes
        if self.spoil and any(self.spoil[0] - m <= ch <= self.spoil[1] + m for ch, m in res.probes):
            res = BlockResult([], [], res.probes, res.coefficients)
        return _DoneJob(res)


def run(rings, runner: bool, seed_section: tuple[float, float] | None = None, spoil: bool = False):
    """(classifier core, its Defect messages, its rescan zones) over the rings, one pass."""
    core = Core(DefectClassifierSettings(nominal_diameter_mm=D_MM, block_m=0.3))
    if seed_section is not None:  # a shifted section found before (e.g. by the other pass)
        lo, hi = seed_section
        f = Finding(type="manufacturing_defect", chainage_m=0.5 * (lo + hi), orientation_deg=0.0, depth_mm=3.0,
                    length_mm=(hi - lo) * 1e3, width_mm=300.0, points=500, confidence=0.9,
                    detected_by="eq13_centre_shift", ch_lo_m=lo, ch_hi_m=hi, ring_wide=True, extra={"rings": 3})
        core.tracked.append(Tracked(defect_id="D09999", revision=0, status="confirmed", finding=f,
                                    record=core._to_record(f, "D09999")))
    if runner:
        core.block_runner = Speculative(core, seed_section if spoil else None)
    out = []
    for k in range(0, len(rings), 32):
        out += core.process_many(rings[k:k + 32])
    out += list(core.on_finish())
    defects = [m.model_dump_json() for s, m in out if s == "analysis/defects"]
    zones = [z.model_dump_json() for s, m in out if s == "analysis/rescan" for z in m.zones]
    return core, defects, zones


def test_blocks_evaluated_by_a_runner_give_the_sequential_result(rings):
    _, seq_defects, seq_zones = run(rings, runner=False)
    core, defects, zones = run(rings, runner=True)
    assert len(seq_defects) >= 8
    assert defects == seq_defects and zones == seq_zones
    assert core.block_runner.jobs >= 5 and core.block_runner.probes  # blocks went out; one-ring events seen
    assert core.blocks_reevaluated == 0  # no section known: the speculation held


def test_a_block_whose_result_a_known_section_changes_is_evaluated_again(rings):
    run_core, _, _ = run(rings, runner=True)
    ch = run_core.block_runner.probes[0][0]
    section = (ch - 0.004, ch + 0.004)
    plain = run(rings, runner=False)[1]
    _, seq_defects, seq_zones = run(rings, runner=False, seed_section=section)
    assert seq_defects != plain  # the section claims that ring: its one-ring weld is gone
    for spoil in (False, True):
        core, defects, zones = run(rings, runner=True, seed_section=section, spoil=spoil)
        assert core.blocks_reevaluated >= 1
        assert defects == seq_defects and zones == seq_zones


def test_a_ring_gets_the_same_background_whichever_rings_it_is_fitted_with(rings):
    def fitted(groups):
        core = Core(DefectClassifierSettings(nominal_diameter_mm=D_MM))
        core.block_runner = Speculative(core)  # records without backgrounds
        recs = core._records(rings)
        coefs = {}
        for g in groups(recs):
            coefs.update(core.fit_backgrounds(g))
        return recs, coefs

    chunked, c_chunked = fitted(lambda recs: [recs[k:k + 32] for k in range(0, len(recs), 32)])
    whole, c_whole = fitted(lambda recs: [recs])
    single, c_single = fitted(lambda recs: [[r] for r in recs])
    assert len(c_whole) > 100 and c_whole.keys() == c_chunked.keys() == c_single.keys()
    for a, b, c in zip(chunked, whole, single):
        assert a.fitted == b.fitted == c.fitted
        assert np.array_equal(a.res0, b.res0, equal_nan=True) and np.array_equal(a.res0, c.res0, equal_nan=True)
        assert np.array_equal(a.coef0, b.coef0) and np.array_equal(a.coef0, c.coef0)
        assert a.noise_mm == b.noise_mm == c.noise_mm
    # and the same as the sequential classifier's, fitted chunk by chunk as the rings arrive
    seq = Core(DefectClassifierSettings(nominal_diameter_mm=D_MM))
    for k in range(0, len(rings), 32):
        for r, a in zip(seq._records(rings[k:k + 32]), chunked[k:k + 32]):
            assert np.array_equal(r.res0, a.res0, equal_nan=True) and r.noise_mm == a.noise_mm
        assert all(np.array_equal(c, c_single[i]) for i, c in seq.last_coefficients.items())


def test_rings_that_no_block_takes_still_get_their_backgrounds(rings):
    seq = Core(DefectClassifierSettings(nominal_diameter_mm=D_MM))
    seq.process_many(rings[:2])
    expected = dict(seq.last_coefficients)
    core = Core(DefectClassifierSettings(nominal_diameter_mm=D_MM))
    core.block_runner = Speculative(core)
    core.process_many(rings[:2])
    list(core.on_finish())
    assert core.block_runner.jobs == 0 and len(expected) == 2
    assert core.ring_coefficients.keys() == expected.keys()
    assert all(np.array_equal(core.ring_coefficients[k], v) for k, v in expected.items())
