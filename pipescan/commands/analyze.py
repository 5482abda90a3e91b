"""`pipescan analyze CLOUD --nominal-diameter-mm D [--wall-mm T --smys-mpa S --maop-mpa P]
--out REPORT.json`: a point cloud file through the live segmenter and defect classifier."""
from __future__ import annotations

import argparse
import sys
import time


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="analyse a point cloud file (PLY, CSV, NPY) into an inspection report",
                       description="Analyse a point cloud of a pipe's inner wall (metres; x along the pipe axis, "
                                   "y left, z up) with the same segmenter and defect classifier as the live "
                                   "pipeline, and write the inspection report as JSON.")
    p.add_argument("cloud", help="PLY (x, y, z [, light, ring, t]), CSV (header x,y,z[,light,ring,t]) or NPY")
    p.add_argument("--nominal-diameter-mm", type=float, required=True, help="blueprint inner diameter")
    p.add_argument("--wall-mm", type=float, help="nominal wall thickness (B31G, POF classes)")
    p.add_argument("--smys-mpa", type=float, help="specified minimum yield strength (B31G)")
    p.add_argument("--maop-mpa", type=float, help="maximum allowable operating pressure (ERF)")
    p.add_argument("--threshold-mm", type=float, default=0.5, help="RANSAC threshold, the scanner error (0.5)")
    p.add_argument("--start-chainage-m", type=float, default=0.0, help="chainage of x = 0")
    p.add_argument("--ring-pitch-mm", type=float, help="slice width along x when the cloud has no ring column")
    p.add_argument("--corrosion-rule", choices=("statistical", "eq12", "both"), default="statistical")
    p.add_argument("--out", required=True, metavar="REPORT.json")
    p.add_argument("--report-dir", metavar="DIR", help="also write the HTML report, figures and coloured PLY here")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--jobs", type=int, metavar="N", help="threads (default: the CPUs available): the main one "
                   "segments, N - 1 evaluate the classifier's blocks; the report is the same for any N")
    p.set_defaults(func=run)


def settings_from(args: argparse.Namespace) -> tuple[dict, dict]:
    from pipescan.errors import InputError

    for name in ("nominal_diameter_mm", "wall_mm", "smys_mpa", "maop_mpa", "threshold_mm"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise InputError(f"--{name.replace('_', '-')} must be positive, got {value}")
    seg = {"nominal_diameter_mm": args.nominal_diameter_mm, "threshold_mm": args.threshold_mm,
           "start_chainage_m": args.start_chainage_m}
    cls = {"nominal_diameter_mm": args.nominal_diameter_mm, "wall_mm": args.wall_mm, "smys_mpa": args.smys_mpa,
           "maop_mpa": args.maop_mpa, "corrosion_rule": args.corrosion_rule}
    return seg, {k: v for k, v in cls.items() if v is not None}


class ProgressLine:
    """A progress line on a terminal (stderr), nothing otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.last = 0.0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last < 0.1 and done < total:
            return
        self.last = now
        rate = done / max(now - self.t0, 1e-9)
        sys.stderr.write(f"\ranalysing: {done:,}/{total:,} points ({100.0 * done / max(total, 1):5.1f} %, "
                         f"{rate / 1e6:.2f} M points/s)")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def keep_freed_memory() -> None:
    """Ask glibc's allocator to keep freed blocks up to 32 MiB for reuse instead of returning them
    to the system: the analysis allocates and frees chunk- and block-sized arrays all along, and
    every block returned is faulted in again, page by page, at the next allocation (some 0.1 s
    of system time on two million points). Elsewhere than glibc, nothing changes."""
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    mallopt(m_mmap_threshold, 32 << 20)   # glibc's largest allowed value
    mallopt(m_trim_threshold, 1 << 30)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pipescan.analysis.cloudio import read_cloud
    from pipescan.analysis.offline import analyse_cloud
    from pipescan.analysis.summary import report_json
    from pipescan.errors import InputError

    from pipescan.analysis.parallel import default_jobs

    seg, cls = settings_from(args)
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs must be at least 1, got {args.jobs}")
    jobs = args.jobs or default_jobs()
    keep_freed_memory()
    cloud = read_cloud(args.cloud)
    result = analyse_cloud(cloud, seg, cls, ProgressLine(not args.quiet), keep_points=bool(args.report_dir),
                           ring_pitch_mm=args.ring_pitch_mm, jobs=jobs)
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(report_json(result.report))
    except OSError as exc:
        raise InputError(f"{out}: cannot write the report: {exc.strerror or exc}") from None
    if args.report_dir:
        from pipescan.analysis.html import write_report_dir

        write_report_dir(Path(args.report_dir), result.report, result.points)
    n = len(result.report.defects)
    if not args.quiet:
        print(f"{len(cloud):,} points, {result.rings} rings, {n} defect{'s' if n != 1 else ''} -> {out}")
    return 0
