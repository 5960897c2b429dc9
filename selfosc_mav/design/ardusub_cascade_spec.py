"""Each axis's stock ArduSub cascade as :mod:`selfosc_mav.design.ardusub` maps a design onto it: the ẍ-feedback gain
the three coefficient equations leave free, the exact inverse, the gains the searches vary and their documented
ranges, ArduSub's defaults and the integrator limit (nothing in the mapping branches on the axis).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.axes import Axis
from selfosc_mav.design.ardusub_gains import (
    DEPTH_DEFAULTS_46,
    DEPTH_RANGES_47,
    YAW_DEFAULTS,
    YAW_RANGES,
    DepthGains,
    Gains,
    YawGains,
    depth_from_ipd,
    yaw_from_ipd,
)
from selfosc_mav.design.ardusub_search import SearchVar

__all__ = ["CASCADES", "Cascade"]


@dataclass(frozen=True)
class Cascade:
    """One axis's cascade as the mapping sees it."""

    free_gain: str
    """The ẍ-feedback gain the three equations leave free, in words."""
    free_values: NDArray[np.float64]
    """Its values scanned for exact solutions (over its documented range)."""
    added_inertia: Callable[[float], float]
    """K_A for a value of the free gain."""
    exact: Callable[[float, float, float, float, float], Sequence[Gains]]
    """(K_I, K_P, K_D, free gain, IMAX) → every exact cascade."""
    search: tuple[SearchVar, ...]
    """The gains the least-squares fallback searches."""
    search_start: tuple[float, ...]
    """ArduSub's defaults of those gains."""
    build: Callable[[list[float], float], Gains]
    """Gains from values of the searched ones and the IMAX."""
    sim_search: tuple[SearchVar, ...]
    """The gains the simulation-based search varies (yaw adds ATC_INPUT_TC)."""
    sim_build: Callable[[list[float], float], Gains]
    defaults: Gains
    """ArduSub's default gains."""
    imax_default: float
    """Default integrator limit (gain-set units)."""
    imax_max: float
    """Its documented maximum."""
    imax_per_command: float
    """Integrator-limit units per command unit (1 yaw; depth: the accel-I term is throttle, u = 2·throttle)."""
    imax_name: dict[str, str]
    """The IMAX parameter by era."""


CASCADES: dict[Axis, Cascade] = {
    Axis.YAW: Cascade(
        free_gain="ATC_RAT_YAW_D",
        free_values=np.linspace(*YAW_RANGES["ATC_RAT_YAW_D"], 41),
        added_inertia=lambda rat_d: rat_d,
        exact=lambda ki, kp, kd, rat_d, imax: yaw_from_ipd(ki, kp, kd, rat_d, imax=imax),
        search=(
            SearchVar("ang_p", 0.05, YAW_RANGES["ATC_ANG_YAW_P"][1], True),
            SearchVar("rat_p", *YAW_RANGES["ATC_RAT_YAW_P"], True),
            SearchVar("rat_i", *YAW_RANGES["ATC_RAT_YAW_I"], True),
            SearchVar("rat_d", *YAW_RANGES["ATC_RAT_YAW_D"], False),
        ),
        search_start=(6.0, 0.18, 0.018, 0.0),
        build=lambda x, imax: YawGains(x[0], x[1], x[2], x[3], 0.15, imax),
        sim_search=(
            SearchVar("ang_p", 0.05, YAW_RANGES["ATC_ANG_YAW_P"][1], True),
            SearchVar("rat_p", *YAW_RANGES["ATC_RAT_YAW_P"], True),
            SearchVar("rat_i", *YAW_RANGES["ATC_RAT_YAW_I"], True),
            SearchVar("rat_d", *YAW_RANGES["ATC_RAT_YAW_D"], False),
            SearchVar("input_tc", *YAW_RANGES["ATC_INPUT_TC"], False),
        ),
        sim_build=lambda x, imax: YawGains(x[0], x[1], x[2], x[3], x[4], imax),
        defaults=YawGains.from_params({}),
        imax_default=YAW_DEFAULTS["ATC_RAT_YAW_IMAX"],
        imax_max=YAW_RANGES["ATC_RAT_YAW_IMAX"][1],
        imax_per_command=1.0,
        imax_name={"4.6": "ATC_RAT_YAW_IMAX", "4.7": "ATC_RAT_YAW_IMAX"},
    ),
    Axis.HEAVE: Cascade(
        free_gain="the acceleration P",
        free_values=np.geomspace(*DEPTH_RANGES_47["PSC_D_ACC_P"], 41),
        added_inertia=lambda acc_p: 2.0 * acc_p,
        exact=lambda ki, kp, kd, acc_p, imax: depth_from_ipd(ki, kp, kd, acc_p, acc_imax=imax),
        search=(
            SearchVar("pos_p", *DEPTH_RANGES_47["PSC_D_POS_P"], True),
            SearchVar("vel_p", *DEPTH_RANGES_47["PSC_D_VEL_P"], True),
            SearchVar("acc_p", *DEPTH_RANGES_47["PSC_D_ACC_P"], True),
            SearchVar("acc_i", 1e-4, DEPTH_RANGES_47["PSC_D_ACC_I"][1], True),
        ),
        search_start=(3.0, 8.0, 0.05, 0.01),
        build=lambda x, imax: DepthGains(x[0], x[1], x[2], x[3], 0.0, imax),
        sim_search=(
            SearchVar("pos_p", *DEPTH_RANGES_47["PSC_D_POS_P"], True),
            SearchVar("vel_p", *DEPTH_RANGES_47["PSC_D_VEL_P"], True),
            SearchVar("acc_p", *DEPTH_RANGES_47["PSC_D_ACC_P"], True),
            SearchVar("acc_i", 1e-4, DEPTH_RANGES_47["PSC_D_ACC_I"][1], True),
        ),
        sim_build=lambda x, imax: DepthGains(x[0], x[1], x[2], x[3], 0.0, imax),
        defaults=DepthGains.from_params({}, "4.6"),
        imax_default=DEPTH_DEFAULTS_46["PSC_ACCZ_IMAX"] * 0.001,
        imax_max=DEPTH_RANGES_47["PSC_D_ACC_IMAX"][1],
        imax_per_command=0.5,
        imax_name={"4.6": "PSC_ACCZ_IMAX", "4.7": "PSC_D_ACC_IMAX"},
    ),
}  # fmt: skip
