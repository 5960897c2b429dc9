"""From an I-PD design to the parameters a vehicle stores.

Dialect ``ipd``: the simulator's native I-PD controller (docs/contracts.md), one parameter per term of
Fig. 3, and with a thruster map the three parameters of its inverse (TDZ, TEXP, TREV: docs/contracts.md,
"Thruster-map compensation"). Dialects ``ardusub-4.6`` and ``ardusub-4.7``: a stock ArduSub's own cascade
gains (ATC_ yaw, PSC_ depth in the era's names and units), mapped by :mod:`selfosc_mav.design.ardusub`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

from selfosc_mav.axes import Axis, spec
from selfosc_mav.design.ardusub import ArduSubMapping, map_design, map_design_steps
from selfosc_mav.design.ardusub_cascade import FirmwareSettings
from selfosc_mav.design.ardusub_cascade_map import run_steps
from selfosc_mav.design.ardusub_gains import Era
from selfosc_mav.design.ardusub_search import PASSES
from selfosc_mav.design.ipd import IPDDesign
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel

#: Dialect names → ArduSub firmware era.
ARDUSUB_DIALECTS: dict[str, Era] = {"ardusub-4.6": "4.6", "ardusub-4.7": "4.7"}

#: Parameters whose name differs between ArduSub eras: (master / 4.7 name, ≤ 4.6 name). Look up new first.
ARDUSUB_ALIASES: dict[str, tuple[str, str]] = {
    "gcs_sysid": ("MAV_GCS_SYSID", "SYSID_MYGCS"),
    "sysid": ("MAV_SYSID", "SYSID_THISMAV"),
    "depth_pos_p": ("PSC_D_POS_P", "PSC_POSZ_P"),
    "depth_vel_p": ("PSC_D_VEL_P", "PSC_VELZ_P"),
    "depth_acc_p": ("PSC_D_ACC_P", "PSC_ACCZ_P"),
    "depth_acc_i": ("PSC_D_ACC_I", "PSC_ACCZ_I"),
    "depth_acc_d": ("PSC_D_ACC_D", "PSC_ACCZ_D"),
    "depth_acc_imax": ("PSC_D_ACC_IMAX", "PSC_ACCZ_IMAX"),
}

#: A parameter that exists only in one dialect, probed in this order by ``--dialect auto``.
DIALECT_PROBES: tuple[tuple[str, str], ...] = (
    ("IPD_YAW_KI", "ipd"),
    ("PSC_D_POS_P", "ardusub-4.7"),
    ("PSC_POSZ_P", "ardusub-4.6"),
)


class IPDGains(Protocol):
    """What a dialect needs of a design (selfosc_mav.design.ipd.IPDDesign has these)."""

    @property
    def KI(self) -> float: ...
    @property
    def KP(self) -> float: ...
    @property
    def KD(self) -> float: ...
    @property
    def k_nl(self) -> float: ...
    @property
    def rate_limit(self) -> float | None: ...
    @property
    def delta_ff(self) -> float: ...


#: The ``ipd`` dialect's thruster-map parameters (docs/contracts.md): dead band, exponent, reverse ratio.
COMPENSATION_SUFFIXES = ("TDZ", "TEXP", "TREV")


def ipd_parameter_names(axis: Axis | str) -> list[str]:
    """The gain parameters the ``ipd`` dialect writes for ``axis``, in write order."""
    prefix = spec(axis).ipd_prefix
    return [prefix + suffix for suffix in ("KI", "KP", "KD", "KNL", "RLIM", "FF")]


def compensation_parameter_names(axis: Axis | str) -> list[str]:
    """The thruster-map parameters of ``axis`` (written after the gains, when the design has a map)."""
    prefix = spec(axis).ipd_prefix
    return [prefix + suffix for suffix in COMPENSATION_SUFFIXES]


def compensation_values(axis: Axis | str, actuator: ThrusterMap | None) -> dict[str, float]:
    """The thruster-map parameters for ``actuator``; none for no map or a linear one merely assumed.

    A map that was identified or declared is written even when linear (0, 1, 1): it puts back the identity
    over a compensation an earlier tune left. An assumed linear map says nothing about the thrusters, so the
    vehicle's parameters are left alone (as before the compensation existed).
    """
    if actuator is None or (actuator.linear and actuator.source == "assumed_linear"):
        return {}
    values = (actuator.dead_band, actuator.exponent, actuator.reverse_ratio)
    return dict(zip(compensation_parameter_names(axis), (float(v) for v in values), strict=True))


def ipd_parameters(axis: Axis | str, design: IPDGains, actuator: ThrusterMap | None = None) -> dict[str, float]:
    """Parameter values of the ``ipd`` dialect: gains as designed, RLIM 0 meaning "no limit", then the thruster
    map's parameters (:func:`compensation_values`) of ``actuator`` or, when None, of the design's own map."""
    limit = design.rate_limit
    rlim = 0.0 if limit is None or not math.isfinite(limit) else float(limit)
    values = [design.KI, design.KP, design.KD, design.k_nl, rlim, design.delta_ff]
    params = dict(zip(ipd_parameter_names(axis), (float(v) for v in values), strict=True))
    mapped = actuator if actuator is not None else getattr(design, "actuator", None)
    params.update(compensation_values(axis, mapped))
    return params


def without_compensation(axis: Axis | str, params: dict[str, float]) -> tuple[dict[str, float], str | None]:
    """``params`` without the thruster-map parameters, for a vehicle that lacks them, and the note to report
    (None when there were none to drop)."""
    names = compensation_parameter_names(axis)
    dropped = [n for n in names if n in params]
    if not dropped:
        return params, None
    kept = {k: v for k, v in params.items() if k not in names}
    nonlinear = not (params.get(names[0], 0.0) == 0.0 and params.get(names[1], 1.0) == 1.0
                     and params.get(names[2], 1.0) == 1.0)  # fmt: skip
    note = (f"the vehicle has no {', '.join(dropped)} (an older simulator or firmware): the thruster map is not "
            "compensated and they were not written"
            + ("; the gains are in the map's force units, so the hold will not follow the model function "
               "near zero thrust" if nonlinear else ""))  # fmt: skip
    return kept, note


def ardusub_mapping(
    axis: Axis | str, dialect: str, design: IPDDesign, *, actuator: ThrusterMap | None = None,
    plant: PlantModel | None = None, settings: FirmwareSettings | None = None,
    passes: tuple[tuple[int, float], ...] = PASSES,
) -> ArduSubMapping:  # fmt: skip
    """The ArduSub cascade for ``design`` in the era of ``dialect`` (``ardusub-4.6`` or ``ardusub-4.7``); with the
    identified thruster map or plant, chosen on the simulated firmware cascade (:func:`map_design`; ``passes``:
    its search's)."""
    return map_design(axis, design, ARDUSUB_DIALECTS[dialect], actuator=actuator, plant=plant, settings=settings,
                      passes=passes)  # fmt: skip


def ardusub_mappings(
    axis: Axis | str, dialect: str, designs: Sequence[IPDDesign], *, settings: FirmwareSettings | None = None,
    passes: tuple[tuple[int, float], ...] = PASSES,
) -> list[ArduSubMapping]:  # fmt: skip
    """:func:`dialect_parameters`' mapping of each design with its own thruster map (the ω0 candidates of one
    identification: tune.design_and_plan), their cascade searches run in lock-step so that each pass simulates the
    gain sets of all of them at once (:func:`~selfosc_mav.design.ardusub_cascade_map.run_steps`): the mappings one
    call each would give, in fewer simulations (FALCON yaw, five candidates: the whole ArduSub 4.7 dry run of
    tests/unit/test_report_golden.py 12.2 s → 7.0 s on a 2-core machine, one BLAS thread)."""
    era = ARDUSUB_DIALECTS[dialect]
    return run_steps([map_design_steps(axis, d, era, actuator=d.actuator, settings=settings, passes=passes)
                      for d in designs])  # fmt: skip


def dialect_parameters(
    axis: Axis | str, dialect: str, design: IPDDesign, *, actuator: ThrusterMap | None = None,
    plant: PlantModel | None = None, settings: FirmwareSettings | None = None,
    passes: tuple[tuple[int, float], ...] = PASSES,
) -> tuple[dict[str, float], ArduSubMapping | None]:  # fmt: skip
    """Parameter values of any dialect, with the ArduSub mapping (None for ``ipd``).

    ``actuator``: the thruster map (None: the design's own, if any). The ``ipd`` dialect compensates it in the
    hold; the ArduSub dialects, whose cascade maps thrust to PWM linearly, choose their gains on the simulated
    firmware cascade around ``plant`` (the identified plant in the map's force units) and the map
    (:func:`selfosc_mav.design.ardusub.map_design`), with ``settings`` (the loop's delay among them). A plant is
    only passed with its map: a plant identified through a non-linear map means nothing without it.

    Raises KeyError for an unknown dialect (the caller names it).
    """
    if dialect == "ipd":
        return ipd_parameters(axis, design, actuator), None
    mapped = actuator if actuator is not None else design.actuator
    mapping = ardusub_mapping(axis, dialect, design, actuator=mapped, plant=plant if mapped is not None else None,
                              settings=settings, passes=passes)  # fmt: skip
    return {k: float(v) for k, v in mapping.params.items()}, mapping
