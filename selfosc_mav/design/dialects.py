"""From an I-PD design to the parameters a vehicle stores.

Dialect ``ipd``: the simulator's native I-PD controller (docs/contracts.md), one parameter per term of
Fig. 3. Stock ArduSub cascades are another dialect (see the ArduSub mapping module when present).
"""

from __future__ import annotations

import math
from typing import Literal, Protocol

AxisName = Literal["yaw", "heave"]

IPD_PREFIX: dict[AxisName, str] = {"yaw": "IPD_YAW_", "heave": "IPD_Z_"}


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


def ipd_parameter_names(axis: AxisName) -> list[str]:
    """The parameters the ``ipd`` dialect writes for ``axis``, in write order."""
    prefix = IPD_PREFIX[axis]
    return [prefix + suffix for suffix in ("KI", "KP", "KD", "KNL", "RLIM", "FF")]


def ipd_parameters(axis: AxisName, design: IPDGains) -> dict[str, float]:
    """Parameter values of the ``ipd`` dialect: gains as designed, RLIM 0 meaning "no limit"."""
    limit = design.rate_limit
    rlim = 0.0 if limit is None or not math.isfinite(limit) else float(limit)
    values = [design.KI, design.KP, design.KD, design.k_nl, rlim, design.delta_ff]
    return dict(zip(ipd_parameter_names(axis), (float(v) for v in values), strict=True))
