"""`pipescan analyze` and `pipescan report` through the real command line."""
import json
import os
import pty
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from pipescan.analysis.cloudio import read_cloud, write_ply
from pipescan.commands.schema import report_schema
from tests.analysis.synthetic import DefectSpec, PipeSpec, generate

ROOT = Path(__file__).resolve().parents[2]
DEFECTS = (DefectSpec("weld_failure", 0.15, 0.0, -2.0, 10.0, 0.0),
           DefectSpec("deformation", 0.35, 90.0, -15.0, 60.0, 50.0),
           DefectSpec("perforation", 0.25, 200.0, 0.0, 0.0, 10.0, light=0.5))


def pipescan(*args, timeout=120, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "pipescan", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def cloud():
    return generate(PipeSpec(diameter_mm=300.0, length_m=0.5, noise_mm=0.2, point_spacing_mm=2.0, defects=DEFECTS), 1)


@pytest.fixture(scope="module")
def files(cloud, tmp_path_factory):
    d = tmp_path_factory.mktemp("clouds")
    npy = d / "pipe.npy"
    np.save(npy, np.column_stack((cloud.xyz, cloud.light, cloud.ring)))
    csv = d / "pipe.csv"
    with open(csv, "w") as fh:
        fh.write("x,y,z,light,ring\n")
        np.savetxt(fh, np.column_stack((cloud.xyz, cloud.light, cloud.ring)), delimiter=",", fmt="%.17g")
    ply = d / "pipe.ply"
    data = np.empty(len(cloud), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("light", "<f4"), ("ring", "<i4")])
    data["x"], data["y"], data["z"] = cloud.xyz.T
    data["light"], data["ring"] = cloud.light, cloud.ring
    header = ("ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex %d\nproperty double x\n"
              "property double y\nproperty double z\nproperty float light\nproperty int ring\nend_header\n" % len(cloud))
    ply.write_bytes(header.encode() + data.tobytes())
    return {"npy": npy, "csv": csv, "ply": ply, "dir": d}


def test_the_three_formats_read_the_same_cloud(files, cloud):
    clouds = [read_cloud(files[k]) for k in ("npy", "csv", "ply")]
    for c in clouds:
        assert np.array_equal(c.xyz, cloud.xyz) and np.array_equal(c.ring, cloud.ring)
        assert np.allclose(c.light, cloud.light)


def test_analyze_twice_gives_byte_identical_reports_valid_against_the_schema(files, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for out, jobs in ((a, 1), (b, 2)):  # the classifier's blocks in a worker thread or not: the same bytes
        r = pipescan("analyze", files["ply"], "--nominal-diameter-mm", 300, "--wall-mm", 8, "--smys-mpa", 359,
                     "--maop-mpa", 7, "--out", out, "--jobs", jobs)
        assert r.returncode == 0, r.stderr
    assert a.read_bytes() == b.read_bytes()
    report = json.loads(a.read_text())
    schema = json.loads((ROOT / "schemas" / "report.schema.json").read_text())
    jsonschema.validate(report, schema)
    assert {d["type"] for d in report["defects"]} == {"weld_failure", "deformation", "perforation"}
    assert abs(report["pipe"]["measured_diameter_mm"] - 300.0) < 0.1
    assert report["pipe"]["points"] == len(read_cloud(files["ply"]))


def test_the_schema_file_is_in_step_with_the_models():
    on_disk = json.loads((ROOT / "schemas" / "report.schema.json").read_text())
    assert on_disk == report_schema()


def test_progress_is_shown_on_a_terminal(files, tmp_path):
    master, slave = pty.openpty()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "pipescan", "analyze", str(files["npy"]), "--nominal-diameter-mm",
                           "300", "--out", str(tmp_path / "r.json")], stdout=subprocess.DEVNULL, stderr=slave,
                          cwd=ROOT, env=env, timeout=120)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    assert proc.returncode == 0 and b"analysing:" in seen and b"points/s" in seen


def bad(path: Path, *extra) -> str:
    r = pipescan("analyze", path, "--nominal-diameter-mm", 300, "--out", path.with_suffix(".json"), *extra)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("pipescan analyze: error: ")
    return r.stderr


def test_bad_inputs_give_one_clear_message(files, cloud, tmp_path):
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    assert "empty" in bad(empty)

    nan = tmp_path / "nan.npy"
    arr = np.column_stack((cloud.xyz, cloud.light, cloud.ring))
    arr[100, 1] = np.nan
    arr[200, 2] = np.inf
    np.save(nan, arr)
    message = bad(nan)
    assert "NaN or infinite" in message and "row 100" in message

    cube = tmp_path / "cube.npy"
    np.save(cube, np.random.default_rng(0).uniform(-0.15, 0.15, (20000, 3)) + [0.3, 0, 0])
    assert "not a pipe" in bad(cube)

    mm = tmp_path / "mm.npy"
    np.save(mm, np.column_stack((cloud.xyz * 1000.0, cloud.light)))
    assert "millimetres" in bad(mm)

    missing = tmp_path / "missing.csv"
    missing.write_text("x,y,light\n0.1,0.2,0.0\n0.2,0.3,0.0\n")
    assert "missing column 'z'" in bad(missing)

    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes(files["ply"].read_bytes()[:5000])
    assert "truncated" in bad(truncated)

    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(os.urandom(4096))
    assert "unreadable NPY" in bad(garbage)

    assert "--jobs must be at least 1" in bad(files["npy"], "--jobs", "0")


def test_report_from_an_analyze_result_and_its_cloud(files, tmp_path):
    out = tmp_path / "r.json"
    assert pipescan("analyze", files["npy"], "--nominal-diameter-mm", 300, "--out", out, "--quiet").returncode == 0
    r = pipescan("report", out, "--cloud", files["npy"], "--out", tmp_path / "html")
    assert r.returncode == 0, r.stderr
    html = (tmp_path / "html" / "report.html").read_text()
    assert "<table>" in html and "data:image/png;base64," in html and "weld failure" in html
    assert "http" not in html.replace("http-equiv", "")   # opens offline: nothing fetched
    for name in ("wall_map.png", "diameter.png", "ovality.png"):
        assert (tmp_path / "html" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ply = read_cloud(tmp_path / "html" / "cloud_classes.ply")
    assert len(ply) == len(read_cloud(files["npy"]))


def test_report_from_a_recording(cloud, tmp_path):
    from mcap.writer import Writer

    from schemas import Defect, RingSegmentation, encode_json, json_schema
    from tests.analysis.synthetic import run_analysis

    _, outs, rings = run_analysis(cloud)
    path = tmp_path / "recording.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        ids = {}
        for stream, model in (("analysis/rings", RingSegmentation), ("analysis/defects", Defect)):
            sid = w.register_schema(model.SCHEMA, "jsonschema", json.dumps(json_schema(model)).encode())
            ids[stream] = w.register_channel(f"pipescan/pig-01/{stream}", "json", sid)
        for m in rings:
            w.add_message(ids["analysis/rings"], m.stamp_ns, encode_json(m), m.stamp_ns)  # archive form
        for s, m in outs:
            if s == "analysis/defects":
                w.add_message(ids[s], m.stamp_ns, encode_json(m), m.stamp_ns)
        w.finish()
    r = pipescan("report", path, "--nominal-diameter-mm", 300, "--out", tmp_path / "rec")
    assert r.returncode == 0, r.stderr
    html = (tmp_path / "rec" / "report.html").read_text()
    assert "deformation" in html and (tmp_path / "rec" / "cloud_classes.ply").exists()
