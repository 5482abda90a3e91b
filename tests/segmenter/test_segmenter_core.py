"""Segmenter core: fits, axis, conventions, labels (eq. 20, Z rule), joins, bad input."""
from dataclasses import replace

import numpy as np
import pytest

from pipescan.errors import RejectedMessage
from pipescan.inprocess import InProcessPipeline
from schemas import LABEL_INLIER, LABEL_OUTER_OUTLIER, LABEL_POSSIBLE_DEFECT, LABEL_SPURIOUS, PointTable
from services.segmenter.config import SegmenterSettings
from services.segmenter.core import Core
from tests.analysis.synthetic import DefectSpec, PipeSpec, batches, generate, two_pass_batches


def segment(spec, seed=0, chunk=16, **settings):
    core = Core(SegmenterSettings(nominal_diameter_mm=spec.diameter_mm, **settings))
    bs = batches(generate(spec, seed))
    out = []
    for k in range(0, len(bs), chunk):
        out += core.segment_many(bs[k:k + chunk])
    return core, out


@pytest.mark.parametrize("diameter", [220.0, 1022.0])
def test_diameter_error_under_0_1_mm(diameter):
    spec = PipeSpec(diameter_mm=diameter, length_m=0.3, noise_mm=0.5, point_spacing_mm=2.0,
                    spurious_in=0.01, spurious_out=0.01)
    _, rings = segment(spec)
    d = 2e3 * np.array([r.radius_m for r in rings])
    assert abs(np.median(d) - diameter) < 0.1
    assert all(r.coverage_deg == 360.0 for r in rings)


def test_tilted_offset_pipe_axis_and_frame_conventions():
    spec = PipeSpec(diameter_mm=400.0, length_m=0.8, noise_mm=0.2, tilt_deg=3.0, offset_mm=(20.0, -15.0),
                    point_spacing_mm=3.0, spurious_in=0, spurious_out=0)
    _, rings = segment(spec)
    late = rings[-1]
    tilt = np.degrees(np.arctan2(late.axis_dir[2], late.axis_dir[0]))
    assert tilt == pytest.approx(3.0, abs=0.05)
    d = 2e3 * np.array([r.radius_m for r in rings[len(rings) // 2:]])
    assert abs(np.median(d) - 400.0) < 0.1  # measured about the real axis, not the frame's x
    # chainage runs along the axis: the last ring sits near the pipe's length
    assert late.chainage_m == pytest.approx(0.8, abs=0.01)
    # orientation: 0 at 12 o'clock, 90 at 3 o'clock (right = -y looking downstream)
    xyz = late.points["xyz_m"]
    o = late.points["orientation_deg"]
    c = np.asarray(late.centre_m)
    rel = xyz - c
    top = np.argmax(rel[:, 2])
    right = np.argmin(rel[:, 1])
    assert min(o[top], 360 - o[top]) < 3.0
    assert o[right] == pytest.approx(90.0, abs=3.0)


def test_labels_eq20_and_the_z_rule():
    dent = DefectSpec("deformation", 0.15, 0.0, -15.0, 60.0, 60.0)
    spec = PipeSpec(diameter_mm=300.0, length_m=0.3, noise_mm=0.1, point_spacing_mm=2.0, spurious_in=0.003,
                    spurious_out=0.01, defects=(dent,))
    cloud = generate(spec, 3)
    core = Core(SegmenterSettings(nominal_diameter_mm=300.0))
    rings = core.segment_many(batches(cloud))
    lab = np.concatenate([r.points["label"] for r in rings])
    dev = np.concatenate([r.points["deviation_mm"] for r in rings])
    ch = np.concatenate([r.points["chainage_m"] for r in rings])
    o = np.concatenate([r.points["orientation_deg"] for r in rings])
    in_dent = (np.abs(ch - 0.15) < 0.02) & (np.minimum(o, 360 - o) < 5)
    assert (lab[in_dent] == LABEL_POSSIBLE_DEFECT).mean() > 0.9     # inside the radius: possible defect
    assert (lab[dev > 2.0] == LABEL_OUTER_OUTLIER).all()            # beyond it: outlier
    far = ~((np.abs(ch - 0.15) < 0.06) & (np.minimum(o, 360 - o) < 20))
    internal = far & (dev < -3.0)
    assert (lab[internal] == LABEL_SPURIOUS).mean() > 0.85          # scattered returns: deleted
    assert (lab[far & (np.abs(dev) < 0.2)] == LABEL_INLIER).all()


def test_return_pass_rings_join_the_outbound_half():
    spec = PipeSpec(diameter_mm=500.0, length_m=0.4, noise_mm=0.5, point_spacing_mm=2.0)
    bs, _, _ = two_pass_batches(spec, 5)
    core = Core(SegmenterSettings(nominal_diameter_mm=500.0))
    rings = [core.segment(b) for b in bs]
    out = [r for r in rings if r.pass_index == 0]
    ret = [r for r in rings if r.pass_index == 1]
    assert all(150 < r.coverage_deg < 200 for r in out)
    assert np.mean([r.coverage_deg > 340 for r in ret]) > 0.9 and core.joined >= 0.9 * len(ret)
    d_out = 2e3 * np.array([r.radius_m for r in out])
    d_ret = 2e3 * np.array([r.radius_m for r in ret])
    assert np.std(d_ret) < np.std(d_out)
    assert abs(np.median(d_ret) - 500.0) < 0.1
    o = np.concatenate([r.points["orientation_deg"] for r in ret])
    assert ((o < 181) | (o > 359)).all()  # the return pass sees the right half: 0-180 deg


def test_failed_rings_still_carry_the_pass_end():
    spec = PipeSpec(diameter_mm=300.0, length_m=0.05, noise_mm=0.1, point_spacing_mm=3.0)
    bs = batches(generate(spec))
    last = bs[-1]
    p = last.points
    tiny = last.model_copy(update={"points": PointTable.from_columns(**{c: p[c][:4] for c in p.names})})
    core = Core(SegmenterSettings(nominal_diameter_mm=300.0))
    out = core.segment_many(bs[:-1] + [tiny])
    assert out[-1].pass_end and out[-1].radius_m == 0.0 and out[-1].inliers == 0
    assert out[0].radius_m > 0


def test_bad_input_is_rejected_with_a_reason():
    spec = PipeSpec(diameter_mm=300.0, length_m=0.01, point_spacing_mm=3.0)
    b = batches(generate(spec))[0]
    cols = {c: b.points[c].copy() for c in b.points.names}
    cols["xyz_m"][3, 1] = np.nan
    core = Core(SegmenterSettings(nominal_diameter_mm=300.0))
    with pytest.raises(RejectedMessage) as exc:
        core.segment(b.model_copy(update={"points": PointTable.from_columns(**cols)}))
    assert exc.value.reason == "nan_points"
    cols = {c: b.points[c].copy() for c in b.points.names}
    cols["light"][5] = np.inf
    with pytest.raises(RejectedMessage) as exc:
        core.segment(b.model_copy(update={"points": PointTable.from_columns(**cols)}))
    assert exc.value.reason == "nan_light"


def test_service_in_process_is_deterministic():
    spec = PipeSpec(diameter_mm=300.0, length_m=0.1, noise_mm=0.3, point_spacing_mm=3.0)
    bs = batches(generate(spec))
    runs = []
    for _ in range(2):
        pipe = InProcessPipeline(["segmenter"], settings={"segmenter": {"nominal_diameter_mm": 300.0}})
        pipe.feed_all(("cloud/points", b.model_copy(update={"seq": k})) for k, b in enumerate(bs))
        runs.append([m.model_dump_json() for m in pipe.outputs_of("analysis/rings")])
    assert len(runs[0]) == len(bs) and runs[0] == runs[1]


def test_ring_tables_hold_what_from_columns_packs_also_with_invalid_points():
    """The segmenter packs its ring tables itself (a chunk at a time); the bytes, the layout and the
    counts must be those of RingTable.from_columns on the same columns, finite or not."""
    from schemas import FLAG_INVALID, RING_COLUMNS, RingTable

    spec = PipeSpec(diameter_mm=300.0, length_m=0.2, noise_mm=0.3, point_spacing_mm=2.0, coverage="upper")
    bs = batches(generate(spec, 2))
    t = bs[3].points
    cols = {name: np.array(t[name]) for name in ("xyz_m", "stamp_ns", "point_index", "light", "flags", "motion_m")}
    cols["xyz_m"][::7] = np.nan
    cols["flags"][::7] |= FLAG_INVALID
    bs[3] = bs[3].model_copy(update={"points": PointTable.from_columns(**cols)})
    core = Core(SegmenterSettings(nominal_diameter_mm=300.0))
    rings = core.segment_many(bs[:8]) + core.segment_many(bs[8:9])
    assert np.isnan(rings[3].points["chainage_m"]).sum() == len(cols["xyz_m"][::7])
    for r, b in zip(rings, bs):
        again = RingTable.from_columns(**{name: r.points[name] for name in RING_COLUMNS})
        assert again.layout == r.points.layout and again.rows == r.points.rows == b.points.rows
        assert again.data == r.points.data
        assert r.inliers == np.count_nonzero(r.points["label"] == LABEL_INLIER)
