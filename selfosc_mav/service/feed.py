"""What a run's callbacks and its link tap turn into events: ``sample`` (at most 20 a second), ``progress``,
the states ``running`` → ``writing`` → ``verifying``, and the worker's log records as ``log`` events.

All of it runs on the run's worker thread, and only publishes (:class:`~selfosc_mav.service.events.EventLog`):
nothing here waits for a reader.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from selfosc_mav.analysis import AnalyzedExperiment, experiment_plans
from selfosc_mav.axes import Axis, spec
from selfosc_mav.config import VehicleProfile
from selfosc_mav.experiment.plan import Progress
from selfosc_mav.link.base import PWM_NEUTRAL_US, Sample, pwm_to_command
from selfosc_mav.service.events import EventLog
from selfosc_mav.tune import TuneOptions

if TYPE_CHECKING:
    from selfosc_mav.service.runs import Run

__all__ = ["PROGRESS_PERIOD_S", "SAMPLE_PERIOD_S", "EventLogHandler", "RunFeed"]

#: Least wall time between two ``sample`` events [s] (at most 20 a second reach the page).
SAMPLE_PERIOD_S = 0.05
#: Least wall time between two ``progress`` events of the same phase and cycle count [s].
PROGRESS_PERIOD_S = 0.2


class RunFeed:
    """What the run's callbacks and the link tap turn into events (all on the worker thread).

    Parameters
    ----------
    run : Run
        The run (its state and events).
    options, profile :
        What it runs, for the number of experiments and the channel.
    set_state : callable
        Moves the run to a state (publishing the ``state`` event).
    note_sample : callable
        Where each sample goes besides the events (the status's heading and depth).
    """

    def __init__(self, run: Run, options: TuneOptions, profile: VehicleProfile,
                 set_state: Callable[[Run, str], None], note_sample: Callable[[Axis, Sample], None]) -> None:
        self.run = run
        self.options = options
        self._set_state = set_state
        self._note_sample = note_sample
        plans = experiment_plans(profile, run.axis, options.arm, options.telemetry_rate_hz)
        self.experiments = len(plans)
        self.channel = plans[0].channel if plans else spec(run.axis).default_channel
        self.experiment: int | None = 1
        self.u: float | None = None
        self.t0: float | None = None
        self._last_sample = 0.0
        self._last_progress = 0.0
        self._progress_key: tuple[str, int] | None = None

    def on_sample(self, axis: Axis, sample: Sample) -> None:
        run = self.run
        self._note_sample(axis, sample)
        if run.state == "writing":  # samples after the parameters are written: the verification step
            self._set_state(run, "verifying")
        now = time.monotonic()
        if now - self._last_sample < SAMPLE_PERIOD_S:
            return
        self._last_sample = now
        if self.t0 is None:
            self.t0 = sample.time_s
        s = spec(axis)
        x = s.to_display(sample.value) if axis == Axis.YAW else -sample.value  # heading [deg], depth [m, down]
        run.events.publish("sample", {"t": sample.time_s - self.t0, "x": x, "u": self.u,
                                      "experiment": self.experiment})

    def on_override(self, channels: Mapping[int, int]) -> None:
        pwm = channels.get(self.channel)
        if pwm is not None:
            self.u = None if pwm == 0 else pwm_to_command(pwm if pwm > 0 else PWM_NEUTRAL_US)

    def on_progress(self, p: Progress) -> None:
        run = self.run
        if run.state == "starting":
            self._set_state(run, "running")
        self.experiment = p.experiment  # a chained run's second experiment flies before on_experiment(1) comes
        now = time.monotonic()
        key = (p.phase, p.cycles)
        if key == self._progress_key and now - self._last_progress < PROGRESS_PERIOD_S:
            return
        self._progress_key, self._last_progress = key, now
        s = spec(run.axis)
        run.events.publish("progress", {
            "experiment": self.experiment, "experiments": self.experiments, "phase": p.phase, "cycles": p.cycles,
            "x_m": s.to_display(p.amplitude) if p.amplitude is not None else None, "unit": s.display_unit,
            "period_s": p.period_s, "time_left_s": p.time_left_s, "elapsed_s": p.elapsed_s,
        })  # fmt: skip

    def on_experiment(self, number: int, exp: AnalyzedExperiment) -> None:
        run = self.run
        s = spec(run.axis)
        run.events.publish("log", {"level": "INFO", "message": (
            f"experiment {number}: X_m {s.to_display(exp.cycle.amplitude):.4g}{s.display_unit}, "
            f"ω {exp.cycle.omega_rad_s:.4g} rad/s, {exp.cycle.cycles_used} periods")})
        self.u = None
        if number >= self.experiments:
            self.experiment = None
            if not self.options.dry_run:
                self._set_state(run, "writing")
        else:
            self.experiment = number + 1


class EventLogHandler(logging.Handler):
    """The worker's log records of INFO and above as ``log`` events of its run."""

    def __init__(self, events: EventLog, thread_id: int) -> None:
        super().__init__(logging.INFO)
        self.events = events
        self.thread_id = thread_id

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread != self.thread_id:
            return
        try:
            self.events.publish("log", {"level": record.levelname, "message": record.getMessage()})
        except Exception:  # never let the page's log break the run
            self.handleError(record)
