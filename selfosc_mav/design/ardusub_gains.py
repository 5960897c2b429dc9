"""ArduSub's own heading and depth cascades: parameter names, ranges, gain sets and their I-PD equivalents.

ArduSub has no I-PD parameters. Its heading hold is an angle P feeding a rate PID, its depth hold a position
P → velocity P → acceleration PID cascade. Both close, around the linear plant α ẍ + ε ẋ = u (u in normalized
command units, the units the design's gains already use, so G = 1), a third-order loop whose characteristic
polynomial is that of an I-PD with an extra ẍ feedback K_A ("added inertia"):

    (α + K_A) s³ + (ε + K_D) s² + K_P s + K_I.

Yaw (§7.1; K_a = ATC_ANG_YAW_P, Kp/Ki/Kd = ATC_RAT_YAW_P/I/D, ψ̇ feedback through the rate loop)::

    K_I = Ki·K_a,   K_P = Kp·K_a + Ki,   K_D = Kp + Kd·K_a,   K_A = Kd.

Depth (§7.2; P_z, P_v = PSC_POSZ_P, PSC_VELZ_P; p_a, i_a, d_a the acceleration PID in command units per m/s²,
i.e. 2·PSC_D_ACC_* (4.7, metre units, throttle = PID + 0.5, throttle_bi = 2·(throttle − 0.5)) or
0.2·PSC_ACCZ_* (≤ 4.6, cm units and throttle = 0.001·PID + 0.5) — both eras give identical physics)::

    K_I = i_a·P_v·P_z,   K_P = P_v·(p_a·P_z + i_a),   K_D = p_a·P_v + i_a,   K_A = p_a   (d_a = 0).

With ArduSub's defaults these are K_I 0.108, K_P 1.098, K_D 0.18 (yaw, per rad) and K_I 0.48, K_P 2.56,
K_D 0.82, K_A 0.1 (depth, per metre), as the reference quotes.

The inverse (:func:`yaw_from_ipd`, :func:`depth_from_ipd`) gives every exact cascade with a given I-PD
equivalent; :mod:`selfosc_mav.design.ardusub` chooses among them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict

from selfosc_mav.errors import DesignError

__all__ = [
    "DEPTH_DEFAULTS_46",
    "DEPTH_RANGES_46",
    "DEPTH_RANGES_47",
    "YAW_DEFAULTS",
    "YAW_RANGES",
    "DepthGains",
    "Equivalent",
    "Era",
    "Gains",
    "YawGains",
    "check_ranges",
    "depth_from_ipd",
    "depth_param_names",
    "in_range",
    "yaw_from_ipd",
    "yaw_param_names",
]

Era = Literal["4.6", "4.7"]
Poly = NDArray[np.float64]

#: Documented ranges (AC_AttitudeControl.cpp / AC_AttitudeControl_Sub.cpp @Range, {Sub} where given).
YAW_RANGES: dict[str, tuple[float, float]] = {
    "ATC_ANG_YAW_P": (0.0, 6.0),  # @Range{Sub}: 0.0 6.000
    "ATC_RAT_YAW_P": (0.10, 2.50),
    "ATC_RAT_YAW_I": (0.010, 1.0),
    "ATC_RAT_YAW_D": (0.0, 0.02),
    "ATC_RAT_YAW_IMAX": (0.0, 1.0),
    "ATC_INPUT_TC": (0.0, 1.0),
}
#: ArduSub defaults (reference §6.2).
YAW_DEFAULTS: dict[str, float] = {
    "ATC_ANG_YAW_P": 6.0, "ATC_RAT_YAW_P": 0.18, "ATC_RAT_YAW_I": 0.018, "ATC_RAT_YAW_D": 0.0,
    "ATC_RAT_YAW_IMAX": 0.222, "ATC_INPUT_TC": 0.15,
}  # fmt: skip
#: ≤ 4.6 names, centimetre units (AC_PosControl.cpp @Range).
DEPTH_RANGES_46: dict[str, tuple[float, float]] = {
    "PSC_POSZ_P": (1.0, 3.0),
    "PSC_VELZ_P": (1.0, 8.0),
    "PSC_ACCZ_P": (0.2, 1.5),
    "PSC_ACCZ_I": (0.0, 3.0),
    "PSC_ACCZ_D": (0.0, 0.4),
    "PSC_ACCZ_IMAX": (0.0, 1000.0),
}
DEPTH_DEFAULTS_46: dict[str, float] = {
    "PSC_POSZ_P": 3.0, "PSC_VELZ_P": 8.0, "PSC_ACCZ_P": 0.5, "PSC_ACCZ_I": 0.1, "PSC_ACCZ_D": 0.0,
    "PSC_ACCZ_IMAX": 100.0,
}  # fmt: skip
_NAMES_46_TO_47 = {
    "PSC_POSZ_P": "PSC_D_POS_P", "PSC_VELZ_P": "PSC_D_VEL_P", "PSC_ACCZ_P": "PSC_D_ACC_P",
    "PSC_ACCZ_I": "PSC_D_ACC_I", "PSC_ACCZ_D": "PSC_D_ACC_D", "PSC_ACCZ_IMAX": "PSC_D_ACC_IMAX",
}  # fmt: skip
#: 4.6 value × this = 4.7 value ("If upgrading from 4.6 this is _ACCZ_P * 0.1"; IMAX permille → throttle).
_SCALE_46_TO_47 = {"PSC_ACCZ_P": 0.1, "PSC_ACCZ_I": 0.1, "PSC_ACCZ_D": 0.1, "PSC_ACCZ_IMAX": 0.001}
#: Master names, metre units: the 4.6 ranges converted by the documented rescaling.
DEPTH_RANGES_47: dict[str, tuple[float, float]] = {
    _NAMES_46_TO_47[n]: (lo * _SCALE_46_TO_47.get(n, 1.0), hi * _SCALE_46_TO_47.get(n, 1.0))
    for n, (lo, hi) in DEPTH_RANGES_46.items()
}


def yaw_param_names(*, imax: bool = False) -> list[str]:
    """ATC_ names the yaw mapping writes (same in both eras), in write order."""
    names = ["ATC_ANG_YAW_P", "ATC_RAT_YAW_P", "ATC_RAT_YAW_I", "ATC_RAT_YAW_D", "ATC_INPUT_TC"]
    return [*names, "ATC_RAT_YAW_IMAX"] if imax else names


def depth_param_names(era: Era, *, imax: bool = False) -> list[str]:
    """PSC_ names the depth mapping writes for ``era``, in write order."""
    names = ["PSC_POSZ_P", "PSC_VELZ_P", "PSC_ACCZ_P", "PSC_ACCZ_I", "PSC_ACCZ_D"]
    if imax:
        names.append("PSC_ACCZ_IMAX")
    return names if era == "4.6" else [_NAMES_46_TO_47[n] for n in names]


class Equivalent(BaseModel):
    """Small-error I-PD equivalent of a cascade: τ = K_I∫e − K_P x − K_D ẋ − K_A ẍ (times the gain G)."""

    model_config = ConfigDict(frozen=True)

    KI: float
    KP: float
    KD: float
    KA: float


@dataclass(frozen=True)
class YawGains:
    """ArduSub's heading cascade: ATC_ANG_YAW_P [1/s], ATC_RAT_YAW_P/I/D (normalized command per rad/s, per
    rad, per rad/s²), ATC_INPUT_TC [s] (target shaping with rate feed-forward), ATC_RAT_YAW_IMAX."""

    ang_p: float
    rat_p: float
    rat_i: float
    rat_d: float = 0.0
    input_tc: float = 0.15
    imax: float = 0.222

    def controller(self) -> Poly:
        """R(s)·(s + K_a): the controller times s, highest power first (K_A, K_D, K_P, K_I)."""
        return np.asarray(np.polymul([self.rat_d, self.rat_p, self.rat_i], [1.0, self.ang_p]), dtype=np.float64)

    def prefilter(self) -> tuple[Poly, Poly]:
        """Reference path: the same polynomial (P on error, rate feed-forward) over the shaping 1/(TC s + 1)."""
        return self.controller(), np.array([self.input_tc, 1.0]) if self.input_tc > 0 else np.array([1.0])

    def equivalent(self, gain: float = 1.0) -> Equivalent:
        return _equivalent(self.controller(), gain)

    def to_params(self, era: Era | None = None, *, imax: bool = False) -> dict[str, float]:
        """The parameters by name (the same names and units in both eras: ``era`` is for symmetry)."""
        values = [self.ang_p, self.rat_p, self.rat_i, self.rat_d, self.input_tc, self.imax]
        return dict(zip(yaw_param_names(imax=imax), values[: 6 if imax else 5], strict=True))

    @classmethod
    def from_params(cls, params: dict[str, float]) -> YawGains:
        d = {**YAW_DEFAULTS, **params}
        return cls(d["ATC_ANG_YAW_P"], d["ATC_RAT_YAW_P"], d["ATC_RAT_YAW_I"], d["ATC_RAT_YAW_D"],
                   d["ATC_INPUT_TC"], d["ATC_RAT_YAW_IMAX"])  # fmt: skip


@dataclass(frozen=True)
class DepthGains:
    """ArduSub's depth cascade in master (4.7) units: PSC_D_POS_P, PSC_D_VEL_P [1/s], PSC_D_ACC_P/I/D (throttle
    per m/s², per m/s, per m/s³), PSC_D_ACC_IMAX (throttle). ``to_params("4.6")`` gives the cm-era values."""

    pos_p: float
    vel_p: float
    acc_p: float
    acc_i: float
    acc_d: float = 0.0
    acc_imax: float = 0.1

    def controller(self) -> Poly:
        """(d_a s² + p_a s + i_a)(s² + P_v s + P_v P_z) in command units (throttle_bi = 2·throttle)."""
        acc = 2.0 * np.array([self.acc_d, self.acc_p, self.acc_i])
        return np.asarray(np.polymul(acc, [1.0, self.vel_p, self.vel_p * self.pos_p]), dtype=np.float64)

    def prefilter(self) -> tuple[Poly, Poly]:
        """Reference path (a depth target jumps; no shaping): (d_a s² + p_a s + i_a)·P_v·P_z."""
        return 2.0 * np.array([self.acc_d, self.acc_p, self.acc_i]) * self.vel_p * self.pos_p, np.array([1.0])

    def equivalent(self, gain: float = 1.0) -> Equivalent:
        return _equivalent(self.controller(), gain)

    def to_params(self, era: Era, *, imax: bool = False) -> dict[str, float]:
        m = {"PSC_D_POS_P": self.pos_p, "PSC_D_VEL_P": self.vel_p, "PSC_D_ACC_P": self.acc_p,
             "PSC_D_ACC_I": self.acc_i, "PSC_D_ACC_D": self.acc_d, "PSC_D_ACC_IMAX": self.acc_imax}  # fmt: skip
        out: dict[str, float] = {}
        for old in depth_param_names("4.6", imax=imax):
            value = m[_NAMES_46_TO_47[old]]
            if era == "4.6":
                out[old] = value / _SCALE_46_TO_47.get(old, 1.0)
            else:
                out[_NAMES_46_TO_47[old]] = value
        return out

    @classmethod
    def from_params(cls, params: dict[str, float], era: Era) -> DepthGains:
        if era == "4.6":  # other parameters (a whole parameter list) are ignored
            d = {**DEPTH_DEFAULTS_46, **{k: v for k, v in params.items() if k in DEPTH_DEFAULTS_46}}
            m = {_NAMES_46_TO_47[k]: v * _SCALE_46_TO_47.get(k, 1.0) for k, v in d.items()}
        else:
            defaults = {_NAMES_46_TO_47[k]: v * _SCALE_46_TO_47.get(k, 1.0) for k, v in DEPTH_DEFAULTS_46.items()}
            m = {**defaults, **{k: v for k, v in params.items() if k in defaults}}
        return cls(m["PSC_D_POS_P"], m["PSC_D_VEL_P"], m["PSC_D_ACC_P"], m["PSC_D_ACC_I"], m["PSC_D_ACC_D"],
                   m["PSC_D_ACC_IMAX"])  # fmt: skip


Gains = YawGains | DepthGains


def _equivalent(ctrl: Poly, gain: float) -> Equivalent:
    c = np.concatenate([np.zeros(max(0, 4 - len(ctrl))), np.asarray(ctrl, dtype=float)])[-4:]
    return Equivalent(KI=gain * float(c[3]), KP=gain * float(c[2]), KD=gain * float(c[1]), KA=gain * float(c[0]))


def yaw_from_ipd(
    KI: float, KP: float, KD: float, rat_d: float = 0.0, input_tc: float = 0.15, imax: float = 0.222
) -> list[YawGains]:
    """All exact cascades with I-PD equivalent (K_I, K_P, K_D) for a given ATC_RAT_YAW_D, largest K_a first.

    Roots of −Kd·K_a³ + K_D·K_a² − K_P·K_a + K_I = 0 with K_a > 0 and Kp = K_D − Kd·K_a > 0, Ki = K_I/K_a > 0;
    empty when none is real (e.g. K_P² < 4·K_D·K_I with Kd = 0). Ranges are not checked here.
    """
    coeffs = [-rat_d, KD, -KP, KI] if rat_d > 0.0 else [KD, -KP, KI]
    roots = np.roots(coeffs)  # leading zeros are dropped: K_D = Kd = 0 leaves K_a = K_I/K_P
    out = []
    for r in roots:
        if abs(r.imag) > 1e-9 * max(1.0, abs(r.real)) or r.real <= 0.0:
            continue
        ka = float(r.real)
        kp = float(KD - rat_d * ka)
        ki = float(KI / ka)
        if kp > 0.0 and ki > 0.0:
            out.append(YawGains(ka, kp, ki, rat_d, input_tc, imax))
    return sorted(out, key=lambda g: -g.ang_p)


def depth_from_ipd(KI: float, KP: float, KD: float, acc_p: float, acc_imax: float = 0.1) -> list[DepthGains]:
    """All exact depth cascades (4.7 units) with I-PD equivalent (K_I, K_P, K_D) for a given PSC_D_ACC_P.

    With p_a = 2·acc_p: roots of −i_a³ + K_D·i_a² − K_P·p_a·i_a + p_a²·K_I = 0 with 0 < i_a < K_D, then
    P_v = (K_D − i_a)/p_a and P_z = K_I/(i_a·P_v). (K_A = p_a is fixed by the choice of acc_p.)
    """
    pa = 2.0 * acc_p
    out = []
    for r in np.roots([-1.0, KD, -KP * pa, pa * pa * KI]):
        if abs(r.imag) > 1e-9 * max(1.0, abs(r.real)):
            continue
        ia = float(r.real)
        if not 0.0 < ia < KD:
            continue
        pv = float((KD - ia) / pa)
        pz = float(KI / (ia * pv))
        out.append(DepthGains(pz, pv, acc_p, ia / 2.0, 0.0, acc_imax))
    return out


def in_range(gains: Gains) -> bool:
    """Every searched gain of ``gains`` inside its documented range."""
    if isinstance(gains, YawGains):
        vals = {"ATC_ANG_YAW_P": gains.ang_p, "ATC_RAT_YAW_P": gains.rat_p, "ATC_RAT_YAW_I": gains.rat_i,
                "ATC_RAT_YAW_D": gains.rat_d}  # fmt: skip
        ranges = YAW_RANGES
    else:
        vals = {"PSC_D_POS_P": gains.pos_p, "PSC_D_VEL_P": gains.vel_p, "PSC_D_ACC_P": gains.acc_p,
                "PSC_D_ACC_I": gains.acc_i}  # fmt: skip
        ranges = DEPTH_RANGES_47
    return all(ranges[k][0] - 1e-12 <= v <= ranges[k][1] + 1e-12 for k, v in vals.items())


def check_ranges(params: dict[str, float]) -> None:
    """DesignError naming the first parameter outside its documented range."""
    ranges = {**YAW_RANGES, **DEPTH_RANGES_46, **DEPTH_RANGES_47}
    for name, value in params.items():
        lo, hi = ranges[name]
        if not (lo - 1e-9 * max(1.0, abs(lo)) <= value <= hi + 1e-9 * max(1.0, abs(hi))) or not math.isfinite(value):
            raise DesignError(f"mapping produced {name} = {value!r} outside [{lo}, {hi}]")
