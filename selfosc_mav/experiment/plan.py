"""What a relay experiment is asked to do and what it hands back: the plan, its envelope, progress, result.

Pure data: no link, no clock. SI units and radians; relay amplitudes in normalized command units.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from selfosc_mav.axes import Axis
from selfosc_mav.enums import StopReason
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.ident.limit_cycle import LimitCycle
from selfosc_mav.ident.relay import RelaySettings

__all__ = ["Envelope", "ExperimentPlan", "ExperimentResult", "Progress", "ProgressCallback"]


@dataclass(frozen=True)
class Envelope:
    """Where the vehicle may go during an experiment. Depths down positive [m]."""

    max_excursion_rad: float = math.pi / 2
    min_depth_m: float = 0.5
    max_depth_m: float = 20.0


@dataclass(frozen=True)
class ExperimentPlan:
    """One relay experiment on one axis (SI units; heading in rad, heave as height in m, up positive)."""

    axis: Axis
    channel: int
    relay: RelaySettings
    setpoint: float | None = None
    """Heading [rad] or height [m] (= −depth) to oscillate about; None = where the vehicle is after settling."""
    depth_start: Literal["setpoint", "band"] = "setpoint"
    """Heave: where the relay oscillates. ``"setpoint"``: at ``setpoint``, reached in ALT_HOLD first;
    ``"band"``: where the vehicle is when that lies in the safe band (the envelope less the expected excursion,
    :func:`~selfosc_mav.experiment.approach.safe_band`), else at the band's nearer edge, reached in ALT_HOLD
    (issue 13: a start 25 m from the setpoint cannot transit within the experiment's time)."""
    settle_s: float = 2.0
    max_duration_s: float = 60.0
    min_cycles: int = 4
    discard_cycles: int = 1
    steady_tol: float = 0.05
    envelope: Envelope = Envelope()
    telemetry_rate_hz: float = 200.0
    min_rate_fraction: float = 0.8
    link_timeout_s: float = 3.0
    arm_if_disarmed: bool = False
    rate_check_s: float = 1.0
    evidence_min_cycles: int | None = 3
    """Stop by evidence: after this many analysed cycles (beyond the discarded ones) stop as soon as the
    relative standard error (per-cycle std / √n / |mean|) of the describing-function α and drags is below
    ``evidence_rel_std``. None: stop only when steady (``min_cycles``, ``steady_tol``) or at the time limit."""
    evidence_rel_std: float = 0.01
    max_cycles: int | None = None
    """Stop after this many analysed cycles (beyond the discarded ones) whatever the evidence; None: no cap."""
    extend_while_drifting: bool = True
    """While the limit cycle is not stationary (:mod:`selfosc_mav.ident.drift`: the per-cycle δ of eq. 6 moves
    smoothly beyond tolerance and noise, as under a drifting current) no stop rule but the time limit applies:
    the experiment goes on, up to ``max_duration_s``, so the refinement's varying bias has the record it needs;
    if it never becomes stationary the record carries a warning note. False: stop as if stationary."""
    echo_rate_hz: float | None = None
    """RC_CHANNELS rate asked for, to record the override echo (command-path delay) and watch for pilot input;
    None: ``telemetry_rate_hz``; 0: do not ask (record none, and run without the pilot watch, warned)."""
    require_pilot_watch: bool = True
    """With the echo asked for (``echo_rate_hz`` not 0) but refused or not arriving: abort (reason
    ``"no_echo"``) rather than run without seeing the pilot. False: warn, note it in the record, go on."""
    pilot_window_s: float = 0.5
    """Least command-path allowance of the pilot watch [s of vehicle time] (PilotWatch ``window_s``)."""
    pilot_mismatches: int = 1
    """Echoes (distinct stamps, within 0.5 s) not explained by our commands that make pilot input. One: a
    pilot fighting a 100–200 Hz override stream shows in only a few reports (the latest override per
    channel wins, and ours come far more often), so waiting for a second one can take seconds."""

    @property
    def echo_rate_asked_hz(self) -> float:
        """The RC_CHANNELS rate to ask for [Hz] (``echo_rate_hz``, or the telemetry rate when None; 0: none)."""
        return self.telemetry_rate_hz if self.echo_rate_hz is None else self.echo_rate_hz


@dataclass(frozen=True)
class Progress:
    """What the experiment is doing, for a terminal line."""

    phase: str
    elapsed_s: float
    cycles: int
    amplitude: float | None
    period_s: float | None
    time_left_s: float
    experiment: int = 1
    """The experiment's number in the tune (1-based): in a chained run (RelayExperiment.run_chain) the one in
    flight, which the tune's per-experiment hook only learns when the whole chain has ended."""


ProgressCallback = Callable[[Progress], None]


@dataclass(frozen=True)
class ExperimentResult:
    """A finished experiment: its record (already saved) and the limit cycle found in it."""

    record: RunRecord
    record_path: Path | None
    limit_cycle: LimitCycle
    stop_reason: StopReason = StopReason.STEADY
    """Why the relay stopped: "evidence" (estimates confident enough), "steady", "max_cycles" or "time_limit"."""
    release_confirmed: bool | None = None
    """Whether the vehicle confirmed the release of the override (None: the link cannot tell)."""
