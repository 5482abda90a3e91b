"""`pipescan analyze --jobs N`: the classifier's blocks evaluated in worker threads give the
byte-identical report for any N; a failing block evaluation is raised, not lost or hung."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipescan.analysis import parallel
from pipescan.analysis.cloudio import CloudData
from pipescan.analysis.offline import analyse_cloud
from pipescan.analysis.summary import report_json
from tests.analysis.synthetic import DefectSpec, PipeSpec, generate

D_MM = 220.0


@pytest.fixture(scope="module")
def cloud():
    # 4.6 m: three offline blocks (2 m each); one defect of every type near each block edge too
    defects = []
    for x0 in (0.3, 1.9, 3.9):
        defects += [DefectSpec("corrosion", x0, 45.0, 0.5, 50.0, 40.0),
                    DefectSpec("weld_failure", x0 + 0.1, 0.0, -2.0, 10.0, 0.0),
                    DefectSpec("perforation", x0 + 0.2, 300.0, 0.0, 0.0, 10.0, light=0.5),
                    DefectSpec("crack", x0 + 0.3, 120.0, 3.0, 20.0, 2.0, angle_deg=10.0),
                    DefectSpec("manufacturing_defect", x0 + 0.4, 200.0, 3.0, 50.0, 0.0),
                    DefectSpec("deformation", x0 + 0.55, 0.0, -9.0, 60.0, 50.0)]
    c = generate(PipeSpec(diameter_mm=D_MM, length_m=4.6, noise_mm=0.3, point_spacing_mm=3.0,
                          defects=tuple(defects)), 4)
    return CloudData(xyz=c.xyz, light=c.light, ring=c.ring.astype(np.int64), t=None, path="pipe.npy")


def analyse(cloud, jobs):
    res = analyse_cloud(cloud, {"nominal_diameter_mm": D_MM}, {"nominal_diameter_mm": D_MM, "wall_mm": 6.0,
                                                                "smys_mpa": 359.0, "maop_mpa": 7.0}, jobs=jobs)
    return report_json(res.report)


def test_the_report_is_byte_identical_for_any_number_of_jobs(cloud, monkeypatch):
    sent = []
    submit = parallel.BlockThreads.submit
    monkeypatch.setattr(parallel.BlockThreads, "submit",
                        lambda self, rings: sent.append(len(rings)) or submit(self, rings))
    one = analyse(cloud, 1)
    assert not sent
    assert len(json.loads(one)["defects"]) >= 12
    for jobs in (2, 3):
        sent.clear()
        assert analyse(cloud, jobs) == one
        assert len(sent) == 2  # the first two blocks went to workers, the last was evaluated here


def test_a_block_that_fails_in_a_worker_is_raised(cloud, monkeypatch):
    import threading

    from services.defect_classifier.core import Core

    here, rules = threading.get_ident(), Core.analyse_block

    def broken(self, rings, known=()):
        if threading.get_ident() != here:
            raise ValueError("broken rule")
        return rules(self, rings, known)

    monkeypatch.setattr(Core, "analyse_block", broken)
    with pytest.raises(ValueError, match="broken rule"):
        analyse(cloud, 2)
    assert not [t for t in threading.enumerate() if t.name.startswith("pipescan-analyze")]  # none left
