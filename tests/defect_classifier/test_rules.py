"""The rule functions on their own."""
import numpy as np
import pytest

from pipescan.analysis.rules import (WallGrid, circular_span_deg, connected_clusters, eq12_flags,
                                     harmonic_background, label_wrapped, neighbour_pairs, principal_extent,
                                     ring_harmonics, series_excursions)


def brute_pairs(p, link, period=None):
    d = p[:, None, :] - p[None, :, :]
    if period is not None:
        d = np.abs(d)
        d = np.where(period > 0, np.minimum(d, np.where(period > 0, period, np.inf) - d), d)
    close = (d ** 2).sum(axis=2) <= link ** 2
    i, j = np.nonzero(np.triu(close, 1))
    return np.stack((i, j), axis=1)


@pytest.mark.parametrize("dims,period", [(2, None), (3, None), (2, np.array([0.0, 50.0]))])
def test_neighbour_pairs_match_brute_force(dims, period):
    p = np.random.default_rng(dims).uniform(0, 50, (400, dims))
    assert np.array_equal(neighbour_pairs(p, 3.0, period), brute_pairs(p, 3.0, period))


def test_z_rule_clusters_join_across_the_circumference_seam():
    arc = np.array([1.0, 2.0, 998.0, 999.5, 500.0])
    pts = np.column_stack((np.zeros(5), arc))
    n, lab = connected_clusters(pts, 3.0, np.array([0.0, 1000.0]))
    assert n == 2 and len(set(lab[:4])) == 1 and lab[4] != lab[0]


def test_eq13_series_finds_a_change_that_returns_not_one_that_stays():
    ch = np.arange(0, 600, 5.0)
    r = np.random.default_rng(0).normal(0, 0.02, len(ch))
    weld = r.copy()
    weld[(ch >= 300) & (ch < 310)] -= 2.0
    ex = series_excursions(ch, weld, np.ones(len(ch), bool), 150, 25, 0.5, 5, 40)
    assert len(ex) == 1 and ex[0].value == pytest.approx(-2.0, abs=0.05) and ex[0].length_mm == pytest.approx(10, abs=5)
    step = r.copy()
    step[ch >= 300] -= 2.0                      # a section change: does not return
    assert series_excursions(ch, step, np.ones(len(ch), bool), 150, 25, 0.5, 5, 40) == []
    long = r.copy()
    long[(ch >= 200) & (ch < 400)] -= 2.0       # longer than a weld
    assert series_excursions(ch, long, np.ones(len(ch), bool), 150, 25, 0.5, 5, 40) == []


def test_ring_harmonics_with_a_mask_recover_the_background_under_a_patch():
    phi = np.linspace(0, 360, 1000, endpoint=False)
    background = 0.3 * np.cos(2 * np.radians(phi - 30))
    patch = np.where(np.abs(phi - 90) < 20, 0.5, 0.0)
    dev = background + patch
    starts = np.array([0])
    unmasked = ring_harmonics(phi, dev, np.ones(1000), starts)
    masked = ring_harmonics(phi, dev, (patch == 0).astype(float), starts)
    res_u = dev - harmonic_background(phi, unmasked, np.array([1000]))
    res_m = dev - harmonic_background(phi, masked, np.array([1000]))
    inside = patch > 0
    assert res_m[inside].mean() == pytest.approx(0.5, abs=0.01)   # the patch's depth
    assert res_u[inside].mean() < 0.45                            # it hides in its own background


def test_eq12_is_the_literal_consecutive_difference():
    dev = np.array([0.0, 0.0, -0.5, -0.5, 0.0, 1.0, 0.0])
    ring = np.zeros(7, dtype=int)
    flags = eq12_flags(dev, ring, np.ones(7, bool))
    assert flags.tolist() == [False, True, False, False, False, False, False]   # 0 - (-0.5) = 0.5


def test_grid_box_sums_wrap_the_circumference_and_labels_join_the_seam():
    g = WallGrid.build(np.array([0, 0, 1]), np.array([0, 9, 9]), np.array([1.0, 2.0, 3.0]), np.ones(3, bool), 3, 10)
    s, n = g.box(1, 3)
    assert s[0, 0] == 3.0 and n[0, 0] == 2 and s[0, 5] == 0
    mask = np.zeros((3, 10), bool)
    mask[1, 0] = mask[1, 9] = mask[2, 5] = True
    count, labels = label_wrapped(mask)
    assert count == 2 and labels[1, 0] == labels[1, 9] != labels[2, 5]


def test_shapes_of_point_sets():
    x = np.linspace(0, 20, 21)
    length, width, angle = principal_extent(x, 0.1 * x)
    assert length == pytest.approx(np.hypot(20, 2), rel=1e-6) and width < 1e-9
    start, end, w = circular_span_deg(np.array([350.0, 5.0, 10.0]))
    assert (start, end, w) == (350.0, 10.0, 20.0)


# -- the optimised rule helpers give exactly what the plain versions give -----------------------

def plain_box_sum(a, k_rows, k_cols):
    """The window sums as first written: concatenated copies, then prefix sums."""
    hr, hc = k_rows // 2, k_cols // 2
    n_rows, n_cols = a.shape
    if hc >= n_cols:
        hc = n_cols // 2
    cols = np.concatenate((a[:, n_cols - hc:], a, a[:, :hc]), axis=1) if hc else a
    c = np.cumsum(np.concatenate((np.zeros((n_rows, 1)), cols), axis=1), axis=1)
    a = c[:, 2 * hc + 1:] - c[:, :n_cols]
    r = np.cumsum(np.concatenate((np.zeros((hr + 1, n_cols)), a, np.zeros((hr, n_cols))), axis=0), axis=0)
    return r[2 * hr + 1:] - r[:n_rows]


def plain_clusters(coords, link, period=None, dense=32):
    """Single linkage through the sorted, deduplicated pairs of `neighbour_pairs` (as first written)."""
    from pipescan.analysis.rules import union_find

    n, dims = coords.shape
    side = link / np.sqrt(dims)
    period = np.zeros(dims) if period is None else period
    cells = np.floor(coords / side).astype(np.int64)
    n_cells = np.where(period > 0, np.maximum(np.floor(period / side).astype(np.int64), 1), 0)
    cells = np.where(n_cells > 0, cells % np.maximum(n_cells, 1), cells)
    lo = cells.min(axis=0)
    mult = np.concatenate(([1], np.cumprod((cells.max(axis=0) - lo + 1)[:-1])))
    vox_keys, voxel = np.unique(((cells - lo) * mult).sum(axis=1), return_inverse=True)
    if len(vox_keys) == 1:
        return 1, np.zeros(n, dtype=np.int64)
    order = np.argsort(voxel, kind="stable")
    counts = np.bincount(voxel)
    rank = np.arange(n) - np.repeat(np.concatenate(([0], np.cumsum(counts)[:-1])), counts)
    stride = np.repeat(np.maximum(1, counts // dense), counts)
    rep = order[(rank % stride == 0) & (rank // stride < dense)]
    pairs = neighbour_pairs(coords[rep], link, period)
    vox_pairs = voxel[rep][pairs] if len(pairs) else np.zeros((0, 2), dtype=np.int64)
    count, lab = union_find(len(vox_keys), vox_pairs[vox_pairs[:, 0] != vox_pairs[:, 1]])
    return count, lab[voxel]


def test_window_sums_equal_the_plain_ones_bit_for_bit():
    rng = np.random.default_rng(3)
    for _ in range(200):
        shape = (int(rng.integers(1, 50)), int(rng.integers(1, 70)))
        a = rng.normal(size=shape) * (rng.random(shape) < 0.7)
        k_rows, k_cols = int(rng.integers(0, 12)) | 1, int(rng.integers(0, 2 * shape[1] + 3)) | 1
        assert np.array_equal(WallGrid(a, a, shape[1]).box(k_rows, k_cols)[0], plain_box_sum(a, k_rows, k_cols))


def test_clusters_equal_those_through_the_sorted_pairs():
    rng = np.random.default_rng(4)
    for trial in range(60):
        dims = int(rng.integers(2, 4))
        p = rng.random((int(rng.integers(2, 500)), dims)) * rng.uniform(5, 100)
        if trial % 3 == 0:
            p = np.round(p)  # coincident points, full voxels
        period = np.array([0.0, rng.choice([0.0, 4.0, 20.0, 100.0])] + [0.0] * (dims - 2))
        link, dense = float(rng.uniform(0.5, 8.0)), int(rng.integers(1, 40))
        n, lab = connected_clusters(p, link, period, dense)
        n0, lab0 = plain_clusters(p, link, period, dense)
        assert n == n0 and np.array_equal(lab, lab0)


def plain_ring_harmonics(orientation_deg, dev_mm, weight, starts, ridge=1e-6):
    """ring_harmonics as first written (its fourteen sums from a stack of products)."""
    phi = np.radians(orientation_deg)
    c1, s1 = np.cos(phi), np.sin(phi)
    c2, s2 = 2.0 * c1 * c1 - 1.0, 2.0 * s1 * c1
    c3, s3 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2
    c4, s4 = c2 * c2 - s2 * s2, 2.0 * s2 * c2
    w = weight.astype(np.float64)
    wd = np.where(w > 0, dev_mm, 0.0) * w
    rows = (w, w * c1, w * s1, w * c2, w * s2, w * c3, w * s3, w * c4, w * s4, wd, wd * c1, wd * s1, wd * c2, wd * s2)
    t = np.add.reduceat(np.stack(rows), starts, axis=1)
    W, C1, S1, C2, S2, C3, S3, C4, S4 = t[:9]
    a = np.empty((len(starts), 5, 5))
    entries = {
        (0, 0): W, (0, 1): C1, (0, 2): S1, (0, 3): C2, (0, 4): S2,
        (1, 1): 0.5 * (W + C2), (1, 2): 0.5 * S2, (1, 3): 0.5 * (C1 + C3), (1, 4): 0.5 * (S3 + S1),
        (2, 2): 0.5 * (W - C2), (2, 3): 0.5 * (S3 - S1), (2, 4): 0.5 * (C1 - C3),
        (3, 3): 0.5 * (W + C4), (3, 4): 0.5 * S4, (4, 4): 0.5 * (W - C4)}
    for (i, j), v in entries.items():
        a[:, i, j] = v
        a[:, j, i] = v
    n = np.maximum(W, 1.0)
    reg = np.zeros((5, 5))
    reg[1:, 1:] = np.eye(4)
    a = a + ridge * n[:, None, None] * reg[None] + 1e-12 * np.eye(5)[None]
    return np.linalg.solve(a, t[9:14].T[:, :, None])[:, :, 0]


def test_ring_harmonics_equal_the_plain_version_bit_for_bit():
    rng = np.random.default_rng(5)
    for trial in range(40):
        counts = rng.integers(1, 1500, size=int(rng.integers(1, 20)))
        n = int(counts.sum())
        orient = rng.uniform(0, 360, n).astype(np.float32).astype(np.float64)
        dev = rng.normal(0, 0.5, n)
        weight = rng.random(n) < 0.8 if trial % 2 else rng.random(n)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        assert np.array_equal(ring_harmonics(orient, dev, weight, starts),
                              plain_ring_harmonics(orient, dev, weight, starts))
