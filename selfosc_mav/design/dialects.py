"""From an I-PD design to the parameters a vehicle stores.

Dialect ``ipd``: the simulator's native I-PD controller (docs/contracts.md), one parameter per term of
Fig. 3. Dialects ``ardusub-4.6`` and ``ardusub-4.7``: a stock ArduSub's own cascade gains (ATC_ yaw, PSC_
depth in the era's names and units), mapped by :mod:`selfosc_mav.design.ardusub`.
"""

from __future__ import annotations

import math
from typing import Protocol

from selfosc_mav.axes import Axis, spec
from selfosc_mav.design.ardusub import ArduSubMapping, map_design
from selfosc_mav.design.ardusub_gains import Era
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


def ipd_parameter_names(axis: Axis | str) -> list[str]:
    """The parameters the ``ipd`` dialect writes for ``axis``, in write order."""
    prefix = spec(axis).ipd_prefix
    return [prefix + suffix for suffix in ("KI", "KP", "KD", "KNL", "RLIM", "FF")]


def ipd_parameters(axis: Axis | str, design: IPDGains) -> dict[str, float]:
    """Parameter values of the ``ipd`` dialect: gains as designed, RLIM 0 meaning "no limit"."""
    limit = design.rate_limit
    rlim = 0.0 if limit is None or not math.isfinite(limit) else float(limit)
    values = [design.KI, design.KP, design.KD, design.k_nl, rlim, design.delta_ff]
    return dict(zip(ipd_parameter_names(axis), (float(v) for v in values), strict=True))


def ardusub_mapping(axis: Axis | str, dialect: str, design: IPDDesign, *, actuator: ThrusterMap | None = None,
                    plant: PlantModel | None = None) -> ArduSubMapping:  # fmt: skip
    """The ArduSub cascade for ``design`` in the era of ``dialect`` (``ardusub-4.6`` or ``ardusub-4.7``); with the
    identified thruster map or plant, chosen on the simulated firmware cascade (:func:`map_design`)."""
    return map_design(axis, design, ARDUSUB_DIALECTS[dialect], actuator=actuator, plant=plant)


def dialect_parameters(
    axis: Axis | str, dialect: str, design: IPDDesign
) -> tuple[dict[str, float], ArduSubMapping | None]:
    """Parameter values of any dialect, with the ArduSub mapping (None for ``ipd``).

    Raises KeyError for an unknown dialect (the caller names it).
    """
    if dialect == "ipd":
        return ipd_parameters(axis, design), None
    mapping = ardusub_mapping(axis, dialect, design)
    return {k: float(v) for k, v in mapping.params.items()}, mapping
