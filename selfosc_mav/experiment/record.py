"""The raw record of one relay experiment, saved on every exit path so nothing measured is lost.

``selfosc-mav analyze RECORD`` redoes identification and design from it offline.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from selfosc_mav.errors import ConfigError
from selfosc_mav.files import write_atomic

Outcome = Literal["running", "complete", "aborted"]


class RunRecord(BaseModel):
    """Everything one relay experiment measured and commanded, in SI units and radians.

    ``value`` is heading [rad] (yaw) or height [m], up positive (heave); ``error`` is what the relay saw,
    e = setpoint − value (heading errors wrapped to (−π, π]); ``command`` is the relay output actually sent,
    in normalized command units after PWM rounding. ``time_s`` is vehicle time.
    """

    model_config = ConfigDict(extra="forbid")

    format: Literal["selfosc-mav-record/1"] = "selfosc-mav-record/1"
    axis: Literal["yaw", "heave"]
    vehicle_system_id: int
    hysteresis: float = Field(gt=0)
    relay_amplitude: float = Field(gt=0)
    relay_offset: float = 0.0
    setpoint: float
    started_utc: str
    outcome: Outcome = "running"
    abort_reason: str | None = None
    message: str = ""
    telemetry_rate_hz: float | None = None
    relay_start_index: int = 0
    """Index of the first sample the relay acted on; samples before it are the settle phase."""
    time_s: list[float] = Field(default_factory=list)
    value: list[float] = Field(default_factory=list)
    rate: list[float] = Field(default_factory=list)
    error: list[float] = Field(default_factory=list)
    command: list[float] = Field(default_factory=list)
    echo_channel: int | None = None
    """RC channel whose RC_CHANNELS reports were recorded (the override echo); None if none were asked for."""
    echo_time_s: list[float] = Field(default_factory=list)
    """Vehicle time of each RC_CHANNELS report of ``echo_channel`` during the relay phase."""
    echo_pwm_us: list[int] = Field(default_factory=list)
    """The PWM [µs] each of those reports showed."""

    def append(self, time_s: float, value: float, rate: float, error: float, command: float) -> None:
        self.time_s.append(time_s)
        self.value.append(value)
        self.rate.append(rate)
        self.error.append(error)
        self.command.append(command)

    @property
    def relay_samples(self) -> int:
        return len(self.time_s) - self.relay_start_index

    def relay_duration_s(self) -> float:
        """Vehicle seconds from the first relay sample to the last."""
        if self.relay_samples < 2:
            return 0.0
        return self.time_s[-1] - self.time_s[self.relay_start_index]

    def mean_sample_interval_s(self) -> float:
        """Mean vehicle-time step between relay samples (0 when there are fewer than two)."""
        n = self.relay_samples
        return self.relay_duration_s() / (n - 1) if n >= 2 else 0.0

    def save(self, path: Path) -> Path:
        return write_atomic(path, self.model_dump_json(indent=None) + "\n")

    @classmethod
    def load(cls, path: Path) -> RunRecord:
        """Read a saved record (ConfigError naming the file if it is missing or not a record)."""
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"cannot read run record {path}: {exc.strerror}") from exc
        except json.JSONDecodeError as exc:
            raise ConfigError(f"run record {path} is not JSON: {exc}") from exc
        try:
            record = cls.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            key = ".".join(str(p) for p in first["loc"])
            raise ConfigError(f"run record {path}: {key}: {first['msg']}") from exc
        lengths = {len(record.time_s), len(record.value), len(record.rate), len(record.error), len(record.command)}
        if len(lengths) != 1:
            raise ConfigError(f"run record {path}: sample arrays differ in length {sorted(lengths)}")
        return record
