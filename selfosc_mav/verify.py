"""Closed-loop check of a tuned vehicle: a step in the hold mode against the model function's step response."""

from __future__ import annotations

import logging
import math

import numpy as np

from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.errors import LinkError
from selfosc_mav.experiment.relay_run import wrap_angle
from selfosc_mav.link.base import MODE_ALT_HOLD, Axis, VehicleLink
from selfosc_mav.report import VerificationSummary

log = logging.getLogger(__name__)


def default_step(axis: Axis) -> float:
    return math.radians(30.0) if axis == "yaw" else 1.0


def verify_step_response(
    link: VehicleLink,
    axis: Axis,
    mf: ModelFunction,
    step: float,
    duration_s: float,
    threshold: float,
    settle_s: float = 2.0,
    timeout_s: float = 3.0,
) -> VerificationSummary:
    """Step the hold mode's target and compare the normalized response with the model function's.

    Heading steps are positive (to starboard); depth steps go down by ``step`` metres (height −step).
    """
    before = link.status().custom_mode
    link.set_mode(MODE_ALT_HOLD)
    try:
        link.flush_samples(axis)
        first = link.next_sample(axis, timeout_s)
        sample = first
        while sample.time_s - first.time_s < settle_s:
            sample = link.next_sample(axis, timeout_s)
        x0 = sample.value
        signed_step = step if axis == "yaw" else -step
        if axis == "yaw":
            link.set_heading_target(wrap_angle(x0 + signed_step))
        else:
            link.set_depth_target(-(x0 + signed_step))
        t0 = sample.time_s
        times, response = [], []
        while sample.time_s - t0 < duration_s:
            sample = link.next_sample(axis, timeout_s)
            moved = wrap_angle(sample.value - x0) if axis == "yaw" else sample.value - x0
            times.append(sample.time_s - t0)
            response.append(moved / signed_step)
            if axis == "yaw" and len(times) % 50 == 0:  # ArduSub honours SET_ATTITUDE_TARGET for 5 s only
                link.set_heading_target(wrap_angle(x0 + signed_step))
    finally:
        try:
            link.set_mode(before)
        except LinkError as exc:
            log.warning("could not restore mode %d after verification: %s", before, exc)
    t = np.asarray(times)
    y = np.asarray(response)
    ym = np.asarray(mf.step_response(t))
    nise = float(np.trapezoid((y - ym) ** 2, t) / np.trapezoid((1.0 - ym) ** 2, t))
    return VerificationSummary(
        step=step, nise=nise, passed=nise <= threshold, threshold=threshold, duration_s=duration_s,
        time_s=t.tolist(), response=y.tolist(), model_response=ym.tolist(),
    )
