"""What can go wrong on the wire, scheduled in emulator time (s since the emulator started)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class FaultPlan(BaseModel):
    """Faults to inject; all off by default. Random choices take ``seed``."""

    model_config = ConfigDict(extra="forbid")

    seed: int = 0
    # lidar
    lidar_garbage_at: list[float] = Field(
        default_factory=list, description="write 40 random bytes into the scan stream"
    )
    lidar_corrupt_prob: float = Field(
        0.0, ge=0, le=1, description="per written chunk: flip one byte"
    )
    lidar_drop_prob: float = Field(0.0, ge=0, le=1, description="per written chunk: drop one byte")
    lidar_stale_scan: bool = Field(
        False, description="the lidar is already scanning at power-up (a scan left running)"
    )
    lidar_health: int = Field(
        0, ge=0, le=2, description="GET_HEALTH status: 0 good, 1 warning, 2 error"
    )
    lidar_stall_at: float | None = Field(
        None, description="the scan stops silently (a hung device) until the next scan request"
    )
    lidar_disconnect_at: float | None = None
    lidar_reconnect_after: float | None = Field(
        None, description="s after the disconnect a new pty appears at the same link"
    )
    # base
    base_bad_checksum_at: list[float] = Field(
        default_factory=list, description="send one feedback frame with a wrong checksum"
    )
    base_garbage_at: list[float] = Field(default_factory=list)
    base_bumper_at: list[float] = Field(
        default_factory=list, description="press the centre bumper for 0.2 s"
    )
    base_silence_at: float | None = Field(
        None, description="stop sending feedback for base_silence_s"
    )
    base_silence_s: float = 0.3
    base_disconnect_at: float | None = None
