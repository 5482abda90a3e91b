"""Settings of the archiver service.

The loss bound after a crash (`kill -9`, power loss) is what sits in the open chunk: at most
`chunk_max_bytes` of messages, at most `chunk_max_age_s` of sensor time, and at most
`flush_interval_s` of wall time, whichever comes first (docs/RECORDINGS.md).
"""
from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from pipescan.config import ServiceConfig, Settings


class ArchiverSettings(Settings):
    path: str = Field("recording.mcap", description="the recording; later segments get -0001, -0002...")
    existing: Literal["continue", "overwrite"] = Field(
        "continue", description="segments already at `path`: continue after them (an archiver restarted "
        "mid-run keeps and serves them) or overwrite them (a new run into the same directory)")
    chunk_max_bytes: int = Field(1 << 20, ge=1024, description="close a chunk at this uncompressed size")
    chunk_max_age_s: float = Field(
        1.0, gt=0, description="close a chunk once sensor time has advanced this far since it opened")
    flush_interval_s: float = Field(
        2.0, ge=0, description="wall-clock backstop: close the open chunk after this long (0 = off)")
    fsync: bool = Field(True, description="fsync after every chunk, so a power cut loses no more than a crash")
    rotate_max_bytes: int = Field(0, ge=0, description="start a new segment at this file size (0 = never)")
    rotate_max_span_s: float = Field(0.0, ge=0, description="start a new segment after this much sensor time (0 = never)")
    foxglove: bool = Field(True, description="also write foxglove.PointCloud / FrameTransform channels")
    serve_history: bool = Field(True, description="answer history queries on pipescan/<robot>/archive/** "
                                "(a named archive: pipescan/<robot>/archives/<archive>/**)")
    archive: str = Field(
        "", pattern=r"^[A-Za-z0-9_-]*$", description="this archive's name, e.g. 'robot' or 'base': its "
        "history queryable and liveliness token are then its own, pipescan/<robot>/archives/<archive> "
        "('': the unnamed archive, pipescan/<robot>/archive/**)")
    # Gap filling (services/archiver/gaps.py): an archive of streams published elsewhere checks each
    # stream's seq continuity and fetches what it lacks from the archive named here.
    fill_from: str = Field("", pattern=r"^[A-Za-z0-9_-]*$",
                           description="archive to fetch missing seq ranges from, e.g. 'robot' ('': off)")
    fill_streams: list[str] = Field(
        default_factory=lambda: ["raw/*", "state/*", "cmd/*", "inspection/*"],
        description="stream patterns checked for gaps (the streams the other archive records)")
    fill_from_zero: bool = Field(True, description="a stream whose first message has seq > 0 lacks 0..seq-1")
    fill_timeout_s: float = Field(60.0, gt=0, description="bound on one fetch (the whole answer)")
    fill_retry_s: float = Field(2.0, ge=0, description="pause before fetching a gap again; doubles with each attempt, up to 30 s")
    fill_max_attempts: int = Field(10, ge=1, description="fetches of one gap before it is given up")
    fill_max_hold_s: float = Field(
        600.0, gt=0, description="wall-clock bound on how long a gap may hold its stream's later messages")
    fill_max_held: int = Field(100000, ge=1, description="bound on the messages held behind gaps, per stream")
    # MCAP metadata record "pipescan": who recorded what. The demo fills these in.
    scenario: str = Field("", description="scenario of the run (the demo passes its file's name or text)")
    pipe_nominal_diameter_mm: float | None = Field(None, gt=0, description="nominal pipe diameter, for the metadata")
    run_config: dict[str, Any] = Field(default_factory=dict, description="configuration of the run, stored as JSON")


class Config(ServiceConfig[ArchiverSettings]):
    settings: ArchiverSettings = ArchiverSettings()
