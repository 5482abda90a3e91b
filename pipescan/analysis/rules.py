"""Table 1 rules of the paper and their sizing, as pure array functions used by the defect
classifier (and by the benchmarks, to show the paper's eq. 12 beside the statistical test).

Inputs are a block of consecutive rings of one pass: a ring table (one row per ring, sorted by
chainage) and the rings' points concatenated ring by ring in scan order. Lengths in millimetres
unless a name says otherwise; orientation in degrees, 0 at 12 o'clock, clockwise downstream.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Only numpy here: these rules run inside `pipescan analyze`, whose whole run (start-up included)
# is timed, and scipy's spatial and image modules cost more to import than most clouds to analyse.


@dataclass
class Finding:
    """One detection of a rule, before the classifier gives it an id."""

    type: str
    chainage_m: float
    orientation_deg: float
    depth_mm: float
    length_mm: float
    width_mm: float
    points: int
    confidence: float
    detected_by: str
    ch_lo_m: float
    ch_hi_m: float
    or_lo_deg: float = 0.0      # clockwise span from or_lo to or_hi
    or_hi_deg: float = 0.0
    ring_wide: bool = False
    extra: dict = field(default_factory=dict)


def circular_mean_deg(deg: np.ndarray, weights: np.ndarray | None = None) -> float:
    a = np.radians(deg)
    w = np.ones_like(a) if weights is None else weights
    return float(np.degrees(np.arctan2((w * np.sin(a)).sum(), (w * np.cos(a)).sum())) % 360.0)


def circular_span_deg(deg: np.ndarray) -> tuple[float, float, float]:
    """Smallest arc containing the angles: (start, end, width) going clockwise from start."""
    if len(deg) == 0:
        return 0.0, 0.0, 0.0
    s = np.sort(np.asarray(deg, dtype=np.float64) % 360.0)
    gaps = np.diff(np.concatenate((s, [s[0] + 360.0])))
    k = int(np.argmax(gaps))
    start = s[(k + 1) % len(s)]
    end = s[k]
    width = (end - start) % 360.0
    return float(start), float(end), float(width)


def union_find(n: int, pairs: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of n nodes joined by `pairs` ((m, 2) int): minimum-label
    propagation with pointer jumping, vectorised. Returns (count, labels 0..count-1)."""
    labels = np.arange(n)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        while True:
            m = np.minimum(labels[i], labels[j])
            before = labels.copy()
            np.minimum.at(labels, i, m)
            np.minimum.at(labels, j, m)
            while True:  # pointer jumping: every node to its root
                nxt = labels[labels]
                if (nxt == labels).all():
                    break
                labels = nxt
            if (labels == before).all():
                break
    _, labels = np.unique(labels, return_inverse=True)
    return int(labels.max()) + 1 if n else 0, labels


def neighbour_pairs(coords: np.ndarray, link: float, period: np.ndarray | None = None) -> np.ndarray:
    """All pairs of points closer than `link` (Euclidean), by hashing the points into cells of
    size `link` and comparing each cell with its neighbours. `period[d]` > 0 makes dimension d
    periodic (the circumference). Returns (m, 2) index pairs i < j, sorted, each once."""
    n = len(coords)
    pairs = _close_pairs(coords, link, period)
    if not len(pairs):
        return pairs
    # a periodic dimension of fewer than three cells can reach the same cell pair twice
    flat = np.unique(pairs[:, 0] * n + pairs[:, 1])
    return np.stack(np.divmod(flat, n), axis=1)


def _close_pairs(coords: np.ndarray, link: float, period: np.ndarray | None = None) -> np.ndarray:
    """`neighbour_pairs` unsorted, a pair possibly twice (enough for connected components)."""
    n, dims = coords.shape
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    period = np.zeros(dims) if period is None else np.asarray(period, dtype=np.float64)
    cells = np.floor(coords / link).astype(np.int64)
    n_cells = np.where(period > 0, np.maximum(np.floor(period / link).astype(np.int64), 1), 0)
    cells = np.where(n_cells > 0, cells % np.maximum(n_cells, 1), cells)
    lo = cells.min(axis=0) - 1
    span = cells.max(axis=0) - lo + 2
    span = np.where(n_cells > 0, np.maximum(n_cells, span), span)
    mult = np.concatenate(([1], np.cumprod(span[:-1])))
    key = ((cells - lo) * mult).sum(axis=1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    # the distinct keys of the sorted keys, their first positions and counts (np.unique's answer)
    first = np.flatnonzero(np.concatenate(([True], skey[1:] != skey[:-1])))
    uniq = skey[first]
    cnt = np.diff(np.concatenate((first, [n])))
    out = []
    offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * dims, indexing="ij"), axis=-1).reshape(-1, dims)
    for off in offsets:
        if tuple(off) < (0,) * dims:
            continue  # each unordered cell pair once (the zero offset pairs a cell with itself)
        nc = cells[order[first]] + off
        wrapped = np.where(n_cells > 0, (nc % np.maximum(n_cells, 1)), nc)
        okey = ((wrapped - lo) * mult).sum(axis=1)
        pos = np.searchsorted(uniq, okey)
        pos = np.minimum(pos, len(uniq) - 1)
        hit = uniq[pos] == okey
        a_cells = np.flatnonzero(hit)
        b_cells = pos[hit]
        if len(a_cells) == 0:
            continue
        # every point of cell a against every point of cell b
        na, nb = cnt[a_cells], cnt[b_cells]
        tot = na * nb
        if tot.sum() == 0:
            continue
        rep = np.repeat(np.arange(len(a_cells)), tot)
        within = np.arange(int(tot.sum())) - np.repeat(np.cumsum(tot) - tot, tot)
        ia = order[first[a_cells][rep] + within // nb[rep]]
        ib = order[first[b_cells][rep] + within % nb[rep]]
        keep = ia < ib if not off.any() else ia != ib
        ia, ib = ia[keep], ib[keep]
        d = coords[ia] - coords[ib]
        if (period > 0).any():
            per = np.where(period > 0, period, np.inf)
            d = np.abs(d)
            d = np.where(period > 0, np.minimum(d, per - d), d)
        close = (d * d).sum(axis=1) <= link * link
        out.append(np.stack((np.minimum(ia[close], ib[close]), np.maximum(ia[close], ib[close])), axis=1))
    if not out:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate(out)


def connected_clusters(coords: np.ndarray, link: float, period: np.ndarray | None = None,
                       dense: int = 32) -> tuple[int, np.ndarray]:
    """Clusters of points closer than `link` to a neighbour (single linkage), as the paper's
    neighbourhood rule asks. Returns (number of clusters, label of each point).

    Points are first joined within voxels of side link / sqrt(d) (any two points of a voxel are
    closer than `link`); voxels are then joined when their closest points are within `link`,
    checked on at most `dense` points per voxel (an even subset of a denser voxel: a voxel that
    full is next to its neighbours' points anyway). Exact for scattered points, where it decides
    what is noise; cheap for dense surfaces, where all pairs would be millions."""
    coords = np.asarray(coords, dtype=np.float64)
    n, dims = coords.shape if coords.ndim == 2 else (0, 0)
    if n == 0:
        return 0, np.zeros(0, dtype=np.int64)
    side = link / np.sqrt(dims)
    period = np.zeros(dims) if period is None else np.asarray(period, dtype=np.float64)
    cells = np.floor(coords / side).astype(np.int64)
    n_cells = np.where(period > 0, np.maximum(np.floor(period / side).astype(np.int64), 1), 0)
    cells = np.where(n_cells > 0, cells % np.maximum(n_cells, 1), cells)
    lo = cells.min(axis=0)
    span = cells.max(axis=0) - lo + 1
    mult = np.concatenate(([1], np.cumprod(span[:-1])))
    key = ((cells - lo) * mult).sum(axis=1)
    vox_keys, voxel = np.unique(key, return_inverse=True)
    n_vox = len(vox_keys)
    if n_vox == 1:
        return 1, np.zeros(n, dtype=np.int64)
    # representatives: every point of a sparse voxel, an even subset of a dense one
    order = np.argsort(voxel, kind="stable")
    counts = np.bincount(voxel, minlength=n_vox)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    rank = np.arange(n) - np.repeat(starts, counts)
    stride = np.repeat(np.maximum(1, counts // dense), counts)
    rep = order[(rank % stride == 0) & (rank // stride < dense)]
    if period is not None and (period > 0).any():
        # a periodic dimension is joined in the pair test below; voxel ids stay as they are
        pass
    # components do not depend on the order of the pairs nor on a pair seen twice: no sort
    pairs = _close_pairs(coords[rep], link, period)
    vox_pairs = voxel[rep][pairs] if len(pairs) else np.zeros((0, 2), dtype=np.int64)
    vox_pairs = vox_pairs[vox_pairs[:, 0] != vox_pairs[:, 1]]
    count, vox_label = union_find(n_vox, vox_pairs)
    return count, vox_label[voxel]


# -- eq. 13: ring-wide changes that return --------------------------------------------------------

@dataclass(frozen=True)
class Excursion:
    rows: np.ndarray        # ring rows of the group, in chainage order
    value: np.ndarray       # mean excursion over the group (scalar or vector)
    peak_sigmas: float      # largest excursion in units of the threshold's noise
    length_mm: float


def series_excursions(ch_mm: np.ndarray, values: np.ndarray, ok: np.ndarray, baseline_half_mm: float,
                      exclude_half_mm: float, min_step: float, n_sigmas: float, max_length_mm: float,
                      min_length_mm: float = 0.0, pitch_mm: float | None = None) -> list[Excursion]:
    """Eq. 13 as a test on a ring series (radius for a weld, centre offset for a manufacturing
    defect): each ring against the median of the rings within `baseline_half_mm` but farther
    than `exclude_half_mm` (so a feature does not hide in its own baseline); consecutive rings
    beyond max(min_step, n_sigmas x robust noise of the series) with a consistent direction form
    a group, kept when it is no longer than `max_length_mm` and the series returns to the
    baseline on both sides (a change that does not return is a section change, not a weld)."""
    vals = np.asarray(values, dtype=np.float64)
    vec = vals.reshape(len(vals), -1)
    idx = np.flatnonzero(ok)
    if len(idx) < 5:
        return []
    ch = ch_mm[idx]
    v = vec[idx]
    pitch = pitch_mm if pitch_mm else (float(np.median(np.diff(ch))) if len(ch) > 1 else 1.0)
    pitch = max(abs(pitch), 1e-6)
    # the baseline window in rings (rings are close to evenly spaced along a pass): W rings on
    # each side, without the E nearest, padded with NaN at the ends; one vectorised median
    w_rings = max(2, int(round(baseline_half_mm / pitch)))
    e_rings = max(0, int(round(exclude_half_mm / pitch)))
    if e_rings >= w_rings:
        e_rings = w_rings - 1
    offsets = np.concatenate((np.arange(-w_rings, -e_rings), np.arange(e_rings + 1, w_rings + 1)))

    def against_baseline(masked: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Excursions from the windowed median of the rings not masked."""
        vm = np.where(masked[:, None], np.nan, v)
        padded = np.concatenate((np.full((w_rings, v.shape[1]), np.nan), vm, np.full((w_rings, v.shape[1]), np.nan)))
        windows = padded[np.arange(len(v))[:, None] + w_rings + offsets[None, :]]      # (n, 2(W-E), d)
        # a ring's components are missing together, so component 0 counts for all of them; the
        # median of the windows with too few rings is not taken (no all-NaN warning to silence,
        # whose global filters are not thread-safe: blocks are evaluated in threads)
        enough = np.isfinite(windows[:, :, 0]).sum(axis=1) >= 3
        base = np.full((len(v), v.shape[1]), np.nan)
        if enough.any():
            base[enough] = np.nanmedian(windows[enough], axis=1)
        exc = v - base
        return exc, np.sqrt((exc * exc).sum(axis=1)), np.isfinite(base).all(axis=1)

    # twice: the second baseline leaves out the rings the first found far off, so that a long
    # feature near the end of the data (a one-sided window) does not shift its neighbours' baseline
    masked = np.zeros(len(v), dtype=bool)
    for _ in range(2):
        exc, mag, have = against_baseline(masked)
        if not have.any():
            return []
        # robust noise: median |e| = 0.6745 sigma for a scalar, median of a 2-D Gaussian's length
        # (Rayleigh) = 1.1774 sigma for a vector
        med = float(np.median(mag[have]))
        noise = 1.4826 * med if vec.shape[1] == 1 else med / np.sqrt(np.log(4.0))
        thr = max(min_step, n_sigmas * noise)
        sig = have & (mag > thr)
        grown = sig | np.concatenate(([False], sig[:-1])) | np.concatenate((sig[1:], [False]))
        if (grown == masked).all():
            break
        masked = grown
    out = []
    k = 0
    while k < len(ch):
        if not sig[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(ch) and sig[j + 1] and float(exc[j + 1] @ exc[k]) > 0 and ch[j + 1] - ch[j] <= 3 * max(pitch, 1e-6):
            j += 1
        length = ch[j] - ch[k] + pitch
        # returns: a ring back to normal on each side, within two rings (the ring across the
        # feature's edge holds points of both sides and may be off either way)
        before = any(k - d >= 0 and have[k - d] and not sig[k - d] and ch[k] - ch[k - d] <= baseline_half_mm
                     for d in (1, 2))
        after = any(j + d < len(ch) and have[j + d] and not sig[j + d] and ch[j + d] - ch[j] <= baseline_half_mm
                    for d in (1, 2))
        if before and after and min_length_mm <= length <= max_length_mm:
            out.append(Excursion(rows=idx[k:j + 1], value=exc[k:j + 1].mean(axis=0).reshape(vals.shape[1:]),
                                 peak_sigmas=float(mag[k:j + 1].max() / max(noise, 1e-9)), length_mm=float(length)))
        k = j + 1
    return out


# -- background of each ring's deviations: low harmonics, refittable without masked points --------

def ring_harmonics(orientation_deg: np.ndarray, dev_mm: np.ndarray, weight: np.ndarray,
                   starts: np.ndarray, ridge: float = 1e-6,
                   trig: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Least-squares fit per ring (consecutive runs starting at `starts`) of
    dev = c0 + c1 cos phi + c2 sin phi + c3 cos 2phi + c4 sin 2phi over the weighted points.

    The normal matrix's entries are products of harmonics, i.e. harmonics up to order 4, so nine
    weighted sums per ring (plus five for the right-hand side) build it. A small ridge on the
    harmonics keeps rings with a narrow arc (a rescan) from ringing. `trig` = (cos, sin) of the
    orientations when the caller has them. Returns (R, 5)."""
    if trig is None:
        phi = np.radians(orientation_deg)
        trig = (np.cos(phi), np.sin(phi))
    c1, s1 = trig
    c2 = 2.0 * c1 * c1 - 1.0
    s2 = 2.0 * s1 * c1
    c3 = c1 * c2 - s1 * s2
    s3 = s1 * c2 + c1 * s2
    c4 = c2 * c2 - s2 * s2
    s4 = 2.0 * s2 * c2
    # the fourteen weighted products, written straight into the rows of one array (no stack)
    rows = np.empty((14, len(weight)))
    w = rows[0]
    w[...] = weight
    wd = rows[9]
    np.multiply(np.where(w > 0, dev_mm, 0.0), w, out=wd)
    for k, h in enumerate((c1, s1, c2, s2, c3, s3, c4, s4), start=1):
        np.multiply(w, h, out=rows[k])
    for k, h in enumerate((c1, s1, c2, s2), start=10):
        np.multiply(wd, h, out=rows[k])
    t = np.add.reduceat(rows, starts, axis=1)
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
    rhs = t[9:14].T
    n = np.maximum(W, 1.0)
    reg = np.zeros((5, 5))
    reg[1:, 1:] = np.eye(4)
    a = a + ridge * n[:, None, None] * reg[None] + 1e-12 * np.eye(5)[None]
    return np.linalg.solve(a, rhs[:, :, None])[:, :, 0]


def harmonic_background(orientation_deg: np.ndarray, coef: np.ndarray, counts: np.ndarray,
                        trig: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The fitted low harmonics at each point (points grouped by ring, `counts` each)."""
    if trig is None:
        phi = np.radians(orientation_deg)
        trig = (np.cos(phi), np.sin(phi))
    c1, s1 = trig
    k = [np.repeat(coef[:, i], counts) for i in range(5)]
    return k[0] + c1 * (k[1] + 2.0 * k[3] * c1) - k[3] + s1 * (k[2] + 2.0 * k[4] * c1)


# -- statistical corrosion --------------------------------------------------------------------------

@dataclass
class WallGrid:
    """Residual sums on a (ring row x orientation cell) grid."""

    s: np.ndarray        # (R, C) sum of residuals
    n: np.ndarray        # (R, C) count
    n_cols: int

    @classmethod
    def build(cls, rows: np.ndarray, cols: np.ndarray, res: np.ndarray, eligible: np.ndarray,
              n_rows: int, n_cols: int, cells: np.ndarray | None = None) -> "WallGrid":
        """`cells`: rows * n_cols + cols when the caller has it (builds several grids)."""
        flat = cells[eligible] if cells is not None else rows[eligible] * n_cols + cols[eligible]
        s = np.bincount(flat, weights=res[eligible], minlength=n_rows * n_cols).reshape(n_rows, n_cols)
        n = np.bincount(flat, minlength=n_rows * n_cols).reshape(n_rows, n_cols).astype(np.float64)
        return cls(s, n, n_cols)

    def box(self, k_rows: int, k_cols: int) -> tuple[np.ndarray, np.ndarray]:
        """Window sums of odd size (rows zero-padded, columns wrapped: the circumference is closed)."""
        return _box_sum(self.s, k_rows, k_cols), np.round(_box_sum(self.n, k_rows, k_cols))


def _box_sum(a: np.ndarray, k_rows: int, k_cols: int) -> np.ndarray:
    """Running sums along the (wrapped) columns, then along the (zero-padded) rows, each as the
    difference of two prefix sums; the prefix sums are taken in place in one padded buffer."""
    hr, hc = k_rows // 2, k_cols // 2
    n_rows, n_cols = a.shape
    if hc >= n_cols:
        hc = n_cols // 2
    c = np.empty((n_rows, n_cols + 2 * hc + 1))
    c[:, 0] = 0.0
    c[:, 1 + hc:1 + hc + n_cols] = a
    if hc:
        c[:, 1:1 + hc] = a[:, n_cols - hc:]
        c[:, 1 + hc + n_cols:] = a[:, :hc]
    np.cumsum(c, axis=1, out=c)
    r = np.zeros((n_rows + 2 * hr + 1, n_cols))
    np.subtract(c[:, 2 * hc + 1:], c[:, :n_cols], out=r[hr + 1:hr + 1 + n_rows])
    np.cumsum(r, axis=0, out=r)
    return r[2 * hr + 1:] - r[:n_rows]


def label_wrapped(mask: np.ndarray) -> tuple[int, np.ndarray]:
    """8-connected components of a (rows x orientation cells) mask, joined across the 0/360
    seam. Returns (count, labels with 0 = background, 1..count)."""
    n_rows, n_cols = mask.shape
    cells = np.flatnonzero(mask.ravel())
    labels = np.zeros(mask.shape, dtype=np.int64)
    if len(cells) == 0:
        return 0, labels
    index = np.full(mask.size, -1, dtype=np.int64)
    index[cells] = np.arange(len(cells))
    r, c = np.divmod(cells, n_cols)
    pairs = []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        rr, cc = r + dr, (c + dc) % n_cols
        ok = rr < n_rows
        other = np.full(len(cells), -1)
        other[ok] = index[rr[ok] * n_cols + cc[ok]]
        hit = other >= 0
        pairs.append(np.stack((np.flatnonzero(hit), other[hit]), axis=1))
    count, lab = union_find(len(cells), np.concatenate(pairs))
    labels.ravel()[cells] = lab + 1
    return count, labels


def eq12_flags(dev_mm: np.ndarray, ring_of: np.ndarray, eligible: np.ndarray,
               lo_mm: float = 0.2, hi_mm: float = 0.8) -> np.ndarray:
    """The paper's eq. 12 on consecutive points of a ring (scan order): diff = |P_i| - |P_i+1|
    (radii from the circle centre, i.e. deviations), corrosion when lo < diff < hi. Returns a
    flag per point (the first point of each flagged pair)."""
    flags = np.zeros(len(dev_mm), dtype=bool)
    if len(dev_mm) < 2:
        return flags
    diff = dev_mm[:-1] - dev_mm[1:]
    pair_ok = (ring_of[:-1] == ring_of[1:]) & eligible[:-1] & eligible[1:]
    flags[:-1] = pair_ok & (diff > lo_mm) & (diff < hi_mm)
    return flags


def principal_extent(x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[float, float, float]:
    """(length along the principal direction, width across it, angle of the principal
    direction from the x axis in degrees) of a point set."""
    if len(x_mm) < 2:
        return 0.0, 0.0, 0.0
    pts = np.column_stack((x_mm - x_mm.mean(), y_mm - y_mm.mean()))
    cov = pts.T @ pts
    w, v = np.linalg.eigh(cov)
    major = v[:, 1]
    along = pts @ major
    across = pts @ v[:, 0]
    return (float(along.max() - along.min()), float(across.max() - across.min()),
            float(np.degrees(np.arctan2(major[1], major[0]))))
