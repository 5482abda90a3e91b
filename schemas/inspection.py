"""State of the inspection procedure (paper Figure 8), published by the inspection controller."""
from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field

from .base import Message

Phase = Literal["init", "homing", "aligning", "outbound", "rescan", "turnaround", "return", "done", "aborted"]


class InspectionState(Message):
    SCHEMA: ClassVar[str] = "pipescan.inspection.InspectionState"
    # 2: the "aligning" phase (the two-position alignment turns before the outbound pass)
    VERSION: ClassVar[int] = 2
    schema_name: Literal["pipescan.inspection.InspectionState"] = "pipescan.inspection.InspectionState"
    schema_version: Literal[2] = 2

    phase: Phase
    pass_index: int = Field(ge=0)
    travelled_m: float
    position_x_m: float
    battery_soc: float = Field(ge=0, le=1)
    allowed_speed_mps: float = Field(ge=0, description="eq. 8-10 bound for the current scan settings")
    commanded_v_mps: float
    rescans_pending: int = Field(ge=0)
    rescans_done: int = Field(ge=0)
    note: str = ""
