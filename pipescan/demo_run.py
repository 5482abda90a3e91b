"""The demo's orchestration: simulator + router + every service as processes, a monitor, an
orderly stop, then the report, the truth and the found-versus-seeded table."""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipescan.config import deep_merge
from pipescan.errors import PipescanError
from pipescan.graph import load_graph
from pipescan.launch import LocalPipeline, Monitor, PipelineError
from pipescan.procs import ManagedProcess, pipescan_argv
from pipescan.scoring import defect_table, found_versus_seeded
from schemas import InspectionReport, PipeSummary

DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "services" / "simulator" / "scenarios" / "default.yaml"


def demo_settings(scenario: Any, run_dir: Path, pty: dict[str, str]) -> dict[str, dict[str, Any]]:
    """The settings each service needs for this scenario: what a site's configuration files hold
    (calibration of this robot, the pipe's blueprint), never the simulator's hidden truth."""
    from services.simulator.scenario import service_settings

    return service_settings(scenario, tvs_port=pty["tvs"], robot_port=pty["robot"],
                            recording=str(run_dir / "recording.mcap"))


def summarise_rings(rings: list, nominal_mm: float) -> PipeSummary:
    if not rings:
        return PipeSummary(nominal_diameter_mm=nominal_mm)
    diam = np.array([2000.0 * r.radius_m for r in rings if r.inliers > 0])
    chain = np.array([r.chainage_m for r in rings])
    wide = [r for r in rings if r.coverage_deg >= 300 and r.inliers > 0]
    return PipeSummary(
        nominal_diameter_mm=nominal_mm,
        measured_diameter_mm=round(float(np.median(diam)), 3) if diam.size else None,
        length_m=round(float(chain.max() - chain.min()), 4) if chain.size else None,
        points=int(sum(r.points.rows for r in rings)), rings=len(rings),
        ovality_pct=None if not wide else round(float(
            max(0.0, np.percentile([2000.0 * r.radius_m for r in wide], 99) -
                np.percentile([2000.0 * r.radius_m for r in wide], 1)) / nominal_mm * 100.0), 4))


def build_report(monitor: Monitor, nominal_mm: float, source: str) -> InspectionReport:
    defects = [d.defect for d in sorted(monitor.defects.values(), key=lambda d: d.defect.chainage_m)
               if d.status != "retracted"]
    return InspectionReport(source=source, pipe=summarise_rings(monitor.rings, nominal_mm), defects=defects)


class LiveInspection:
    """A simulated inspection as the demo runs it: a router, the simulator on its pseudo-terminals
    and every service of the graph as a process on loopback, with a monitor on the bus. `start`
    brings them up in order (every consumer alive before the source, so nothing is published
    unheard); `check` raises if a process died; `stop` stops the simulator, then the services
    (they drain in graph order), and returns their exit codes. The demo and the restart tests
    share it, so they start a run the same way."""

    def __init__(self, scenario_file: Path, out_dir: Path, robot: str = "pig-01", seed: int | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None) -> None:
        from services.simulator.scenario import Scenario

        self.scenario_file = scenario_file
        self.scenario = Scenario.load(scenario_file)  # refuses a bad scenario before anything starts
        self.out_dir = out_dir
        self.robot = robot
        self.seed = seed
        self.overrides = overrides or {}
        self.services = load_graph().topological_order()
        unknown = set(self.overrides) - set(self.services)
        if unknown:
            raise PipescanError(f"--set names unknown services: {sorted(unknown)}")
        self.pipeline = LocalPipeline(run_dir=out_dir, robot=robot, services=self.services)
        sim_args = ["simulate", "--scenario", str(scenario_file), "--out", str(out_dir),
                    "--pty-dir", str(out_dir / "dev"), "--rate", "max"]
        if seed is not None:
            sim_args += ["--seed", str(seed)]
        self.simulator = ManagedProcess("simulator", pipescan_argv(*sim_args), out_dir / "logs" / "simulator.log",
                                        stdout_pipe=True)
        self.monitor: Monitor | None = None

    def start(self) -> Monitor:
        pipeline, services, scenario = self.pipeline, self.services, self.scenario
        pipeline.start_router()
        self.simulator.start()
        assert self.simulator.proc is not None and self.simulator.proc.stdout is not None
        ready = json.loads(self.simulator.proc.stdout.readline() or "{}")
        if ready.get("event") != "ready":
            raise PipelineError(f"the simulator did not start; see {self.simulator.log_path}")
        settings = demo_settings(scenario, self.out_dir, {"tvs": ready["tvs"], "robot": ready["robot"]})
        pipeline.settings = {name: deep_merge(settings.get(name, {}), self.overrides.get(name, {}))
                             for name in services}
        # the recording carries the run's configuration, so a replay redoes exactly this run
        pipeline.settings["archiver"] = deep_merge(pipeline.settings.get("archiver", {}), {
            "pipe_nominal_diameter_mm": scenario.pipe.nominal_diameter_mm,
            "run_config": {"scenario": self.scenario_file.name,
                           "seed": self.seed if self.seed is not None else scenario.sim.seed,
                           "settings": {n: pipeline.settings[n] for n in services if n != "archiver"}}})
        self.monitor = Monitor(pipeline.bus_config(), self.robot).start()
        consumers = [s for s in services if s != "acquisition_bridge"]
        for name in consumers:
            pipeline.start_service(name)
        self.monitor.wait_alive(consumers, 60, pipeline.check)
        pipeline.start_service("acquisition_bridge")
        return self.monitor

    def check(self) -> None:
        """Raise PipelineError naming the process that died."""
        self.pipeline.check()
        if not self.simulator.alive():
            raise PipelineError(f"the simulator died (exit code {self.simulator.returncode}); "
                                f"see {self.simulator.log_path}")

    def stop(self) -> tuple[int | None, dict[str, int | None]]:
        """(the simulator's exit code, each service's)"""
        sim_code = self.simulator.stop(30)
        return sim_code, self.pipeline.stop()


def run_demo(scenario_path: str | None, seed: int | None, out_dir: Path, robot: str, timeout_s: float,
             overrides: dict[str, dict[str, Any]], progress: Any) -> int:
    from pipescan.commands.demo import clean_run_dir

    scenario_file = Path(scenario_path) if scenario_path else DEFAULT_SCENARIO
    run = LiveInspection(scenario_file, out_dir.resolve(), robot, seed, overrides)  # checks before clean-up
    clean_run_dir(out_dir)
    out_dir = run.out_dir
    scenario = run.scenario
    monitor: Monitor | None = None
    exit_code = 1
    failure = ""
    sim_code: int | None = None
    codes: dict[str, int | None] = {}
    try:
        monitor = run.start()
        deadline = time.monotonic() + timeout_s
        while True:
            run.check()
            snap = monitor.snapshot()
            progress.show(snap)
            st = snap["state"]
            if st is not None and st.phase in ("done", "aborted"):
                break
            if time.monotonic() > deadline:
                raise PipelineError(f"the inspection did not finish within {timeout_s:.0f} s")
            time.sleep(0.2)
        progress.done()
        exit_code = 0 if st.phase == "done" else 1
        if st.phase == "aborted":
            failure = f"the inspection was aborted: {st.note}"
    except PipescanError as exc:
        progress.done()
        failure = str(exc)
    finally:
        sim_code, codes = run.stop()
        if monitor is not None:
            time.sleep(0.3)
    if sim_code not in (0, None) and not failure:
        failure = f"the simulator exited with {sim_code}"
    bad = {n: c for n, c in codes.items() if c != 0}
    if bad and not failure:
        failure = "services did not stop cleanly: " + ", ".join(f"{n} ({c})" for n, c in bad.items())
    if monitor is None:
        print(f"demo failed: {failure}")
        return 1
    try:
        report = build_report(monitor, scenario.pipe.nominal_diameter_mm, source=f"demo of {scenario_file.name}")
        (out_dir / "report.json").write_text(report.model_dump_json(indent=2) + "\n")
        text = [defect_table(report)]
        truth_path = out_dir / "truth.json"
        if truth_path.exists():
            truth = InspectionReport.model_validate_json(truth_path.read_text())
            text.append(found_versus_seeded(report, truth))
        text.append(health_table(monitor))
        (out_dir / "report.txt").write_text("\n\n".join(text) + "\n")
        print("\n\n".join(text))
    finally:
        monitor.close()
    print(f"\nrun directory: {out_dir}")
    if failure:
        print(f"demo failed: {failure}")
        return 1
    return exit_code


def health_table(monitor: Monitor) -> str:
    lines = [f"{'service':<22}{'state':<10}{'in':>9}{'out':>9}{'rejected':>10}"]
    for name in load_graph().topological_order():
        h = monitor.health.get(name)
        if h is None:
            lines.append(f"{name:<22}{'(none)':<10}")
            continue
        lines.append(f"{name:<22}{h.state:<10}{sum(h.messages_in.values()):>9}{sum(h.messages_out.values()):>9}"
                     f"{sum(h.rejected.values()):>10}" + (f"  {h.rejected}" if h.rejected else ""))
    return "\n".join(lines)
