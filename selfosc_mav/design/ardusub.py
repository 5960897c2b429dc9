"""From an I-PD design to a stock ArduSub's own cascade gains, and back (reference ardusub-mavlink.md §6, §7).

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

Mapping (design → cascade)
--------------------------
The target is the model function's denominator: c3/c0 = a3, c2/c0 = a2, c1/c0 = a1 for the closed loop's
coefficients c_i. Four ArduSub gains against three equations leave one free choice in each axis; it is the
ẍ-feedback gain (ATC_RAT_YAW_D, resp. the acceleration P). Given it, K_I = (α + K_A)/a3 (the acceleration
feedback acts like added mass/inertia and is accounted for here), K_P = a1·K_I, K_D = a2·K_I − ε, and the
remaining gains follow from a cubic: yaw −Kd·K_a³ + K_D·K_a² − K_P·K_a + K_I = 0 (with Kd = 0 the reference's
quadratic K_D·K_a² − K_P·K_a + K_I = 0), depth −i_a³ + K_D·i_a² − K_P·p_a·i_a + p_a²·K_I = 0.

* **Exact solutions exist** (a real positive root with every gain inside ArduSub's documented range,
  :data:`YAW_RANGES`, :data:`DEPTH_RANGES_47`): the free gain is scanned over its range and the solution whose
  *predicted step response* (poles of G_m, plus the cascade's zeros, below) has the smallest NISE against the
  model function is taken.
* **No exact solution** (e.g. K_D < 0, as the paper's own FALCON yaw design has; K_P² < 4·K_D·K_I with
  Kd = 0, which is the case of every Bessel design on a plant with little damping; or roots outside the
  ranges): the **feasibility criterion** is least squares on the logarithms of the normalized
  characteristic-polynomial coefficients, Σ_i (ln(c_i/c0) − ln a_i)², i = 1..3, minimized over the box of
  documented ranges (bounded L-BFGS-B from several starts, ArduSub's defaults among them). Ties (a
  one-parameter family of minima) are broken by the predicted NISE. The result's poles, zeros and predicted
  NISE are reported, so a user sees how far from the model function the stock structure lands.

NISE = ∫(y − y_m)² dt / ∫(1 − y_m)² dt over 12/ω0 — the metric of tune.py's verification step.

What differs from a true I-PD
-----------------------------
* **Proportional on error.** ArduSub's P terms act on the error (angle P → rate demand; position P →
  velocity demand), not on the measurement, so the reference path has zeros the I-PD has not: yaw
  R(s)·(s + K_a) with R(s) = Kd s² + Kp s + Ki (target-rate feed-forward on, ``ATC_RATE_FF_ENAB`` = 1), depth
  (d_a s² + p_a s + i_a)·P_v·P_z. In yaw ArduSub's input shaping is a first-order prefilter 1/(TC s + 1) on the
  heading target (``ATC_INPUT_TC``, 0–1 s; default 0.15 ≈ 1/K_a cancels the (s + K_a) zero exactly): the
  mapping chooses TC to cancel the slowest zero it can (within 0–1 s) and reports what is left. Note that
  ATC_INPUT_TC also shapes roll and pitch pilot input. Depth targets set by SET_POSITION_TARGET_GLOBAL_INT
  jump (no shaping), so the zero −i_a/p_a stays; it is part of the predicted NISE.
* **sqrt_controller.** The angle and position P are linear only for small errors (|e| < a_max/P²; yaw
  a_max = ATC_ACCEL_Y_MAX/2 capped at 120 °/s², depth PILOT_ACCEL_Z); beyond that the demand grows as a
  square root, and it is capped by ATC_RATE_Y_MAX / ATC_SLEW_YAW and PILOT_SPEED_UP/DN. The mapping is the
  small-error equivalent.
* **IMAX and filters.** The integrators saturate at ±IMAX (ATC_RAT_YAW_IMAX, PSC_ACCZ_IMAX / PSC_D_ACC_IMAX)
  and the PIDs filter target, error and derivative (ATC_RAT_YAW_FLTT/FLTE/FLTD, PSC_*_FLT*); the mapping
  ignores the filters (their poles are 5–20 Hz, far above the model function's ω0).
* **The k_xx channel** (k̃_xx·|ẋ|ẋ of a nonlinear design) has no ArduSub home: the plant is linearized as
  ε = k̃_x (linear/affine structure) + k̃_xx·``speed_ref`` (nonlinear/affine), ``speed_ref`` = 0 by default
  (small-signal: near the setpoint the quadratic drag vanishes); on large steps the quadratic drag then adds
  damping the model function does not have.
* **The bias δ** has no feed-forward parameter (MOT_THST_HOVER is forced to 0.5 in ArduSub): it is left to
  the integrator (rate-I in yaw, acceleration-I in depth) as its expected steady level. If ±IMAX could not
  hold 1.25·|δ̃|, IMAX is raised (within its range) and written too; otherwise it is left alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, computed_field, field_serializer
from scipy import optimize, signal

from selfosc_mav.design.ipd import IPDDesign
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.errors import DesignError

__all__ = [
    "DEPTH_DEFAULTS_46",
    "DEPTH_RANGES_46",
    "DEPTH_RANGES_47",
    "YAW_DEFAULTS",
    "YAW_RANGES",
    "ArduSubMapping",
    "DepthGains",
    "Equivalent",
    "Era",
    "YawGains",
    "closed_loop",
    "depth_from_ipd",
    "depth_param_names",
    "map_design",
    "predicted_nise",
    "yaw_from_ipd",
    "yaw_param_names",
]

Era = Literal["4.6", "4.7"]
Axis = Literal["yaw", "heave"]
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
}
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
}
_NAMES_46_TO_47 = {
    "PSC_POSZ_P": "PSC_D_POS_P", "PSC_VELZ_P": "PSC_D_VEL_P", "PSC_ACCZ_P": "PSC_D_ACC_P",
    "PSC_ACCZ_I": "PSC_D_ACC_I", "PSC_ACCZ_D": "PSC_D_ACC_D", "PSC_ACCZ_IMAX": "PSC_D_ACC_IMAX",
}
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

    def to_params(self, *, imax: bool = False) -> dict[str, float]:
        values = [self.ang_p, self.rat_p, self.rat_i, self.rat_d, self.input_tc, self.imax]
        return dict(zip(yaw_param_names(imax=imax), values[: 6 if imax else 5], strict=True))

    @classmethod
    def from_params(cls, params: dict[str, float]) -> YawGains:
        d = {**YAW_DEFAULTS, **params}
        return cls(d["ATC_ANG_YAW_P"], d["ATC_RAT_YAW_P"], d["ATC_RAT_YAW_I"], d["ATC_RAT_YAW_D"],
                   d["ATC_INPUT_TC"], d["ATC_RAT_YAW_IMAX"])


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
             "PSC_D_ACC_I": self.acc_i, "PSC_D_ACC_D": self.acc_d, "PSC_D_ACC_IMAX": self.acc_imax}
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
        if era == "4.6":
            d = {**DEPTH_DEFAULTS_46, **params}
            m = {_NAMES_46_TO_47[k]: v * _SCALE_46_TO_47.get(k, 1.0) for k, v in d.items()}
        else:
            defaults = {_NAMES_46_TO_47[k]: v * _SCALE_46_TO_47.get(k, 1.0) for k, v in DEPTH_DEFAULTS_46.items()}
            m = {**defaults, **params}
        return cls(m["PSC_D_POS_P"], m["PSC_D_VEL_P"], m["PSC_D_ACC_P"], m["PSC_D_ACC_I"], m["PSC_D_ACC_D"],
                   m["PSC_D_ACC_IMAX"])


Gains = YawGains | DepthGains


def _equivalent(ctrl: Poly, gain: float) -> Equivalent:
    c = np.concatenate([np.zeros(max(0, 4 - len(ctrl))), np.asarray(ctrl, dtype=float)])[-4:]
    return Equivalent(KI=gain * float(c[3]), KP=gain * float(c[2]), KD=gain * float(c[1]), KA=gain * float(c[0]))


def closed_loop(gains: Gains, alpha: float, damping: float) -> tuple[Poly, Poly]:
    """(numerator, denominator) of target → x around α ẍ + ε ẋ = u, highest power first.

    Denominator s²(α s + ε) + controller(s) (times the prefilter's denominator for yaw).
    """
    ctrl = gains.controller()
    char = np.polyadd([alpha, damping, 0.0, 0.0], ctrl)
    num, pre = gains.prefilter()
    return np.trim_zeros(np.asarray(num, dtype=float), "f"), np.polymul(char, pre)


def _char_poly(gains: Gains, alpha: float, damping: float) -> Poly:
    return np.asarray(np.polyadd([alpha, damping, 0.0, 0.0], gains.controller()), dtype=np.float64)


@lru_cache(maxsize=32)
def _model_step_cached(mf: ModelFunction, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t = np.linspace(0.0, 12.0 / mf.omega0_rad_s, n)
    return t, np.asarray(mf.step_response(t), dtype=float)


def _model_step(mf: ModelFunction, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t, ym = _model_step_cached(mf, n)
    return t.copy(), ym.copy()


def _step(num: Poly, den: Poly, t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit step response of num/den (stable, proper) at t, by modal decomposition (lsim if defective)."""
    a, b, c, d = signal.tf2ss(num, den)
    w, v = np.linalg.eig(a)
    if np.linalg.cond(v) > 1e8 or np.any(np.abs(w) < 1e-12):
        _, y = signal.step(signal.lti(num, den), T=t)
        return np.asarray(y, dtype=float)
    vb = np.linalg.solve(v, b).ravel()
    cv = (c @ v).ravel()
    modes = (np.exp(np.outer(t, w)) - 1.0) / w
    return np.asarray((modes * (cv * vb)).sum(axis=1).real + float(d.ravel()[0]), dtype=float)


def predicted_nise(gains: Gains, alpha: float, damping: float, mf: ModelFunction,
                   n: int = 1200) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """NISE of the linear closed loop's unit step against G_m over 12/ω0; also (t, y, y_m)."""
    t, ym = _model_step(mf, n)
    num, den = closed_loop(gains, alpha, damping)
    if not np.all(np.isfinite(den)) or np.any(np.roots(den).real >= 0.0):
        return math.inf, t, np.full_like(t, np.nan), ym
    y = _step(num, den, t)
    nise = float(np.trapezoid((y - ym) ** 2, t) / np.trapezoid((1.0 - ym) ** 2, t))
    return nise, t, y, ym


# -- the inverse: I-PD gains → cascade gains ---------------------------------------------------------------


def yaw_from_ipd(KI: float, KP: float, KD: float, rat_d: float = 0.0, input_tc: float = 0.15,
                 imax: float = 0.222) -> list[YawGains]:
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


# -- the mapping of a design ---------------------------------------------------------------------------------


class ArduSubMapping(BaseModel):
    """The cascade gains chosen for a design, and what the linear closed loop then does.

    JSON: the fields but ``gains`` (``params`` holds them by name), the plant as ``plant`` {alpha, damping},
    ``target``/``achieved`` as ``target_equivalent``/``achieved_equivalent``, and poles and zeros as
    [re, im] pairs.
    """

    model_config = ConfigDict(frozen=True, serialize_by_alias=True, use_attribute_docstrings=True)

    axis: Axis
    era: Era
    gains: YawGains | DepthGains = Field(exclude=True)
    params: dict[str, float]
    exact: bool
    """True: the closed loop's poles are exactly the model function's; False: least-squares nearest."""
    criterion: str
    alpha: float = Field(exclude=True)
    """α̃ of the linear plant the cascade was mapped on."""
    damping: float = Field(exclude=True)
    """ε, the plant's linear(ized) damping."""
    target: Equivalent = Field(serialization_alias="target_equivalent")
    """The I-PD equivalent the model function asks for, given the chosen acceleration feedback K_A."""
    achieved: Equivalent = Field(serialization_alias="achieved_equivalent")
    """The chosen cascade's I-PD equivalent."""
    poles: list[complex]
    zeros: list[complex]
    model_poles: list[complex]
    poly_error: float
    """Σ (ln(c_i/c0) − ln a_i)² of the closed loop's normalized characteristic polynomial (0 when exact)."""
    nise_predicted: float
    nise_defaults: float
    """Predicted NISE of ArduSub's default gains on the same identified plant."""
    notes: tuple[str, ...] = ()

    @computed_field  # type: ignore[prop-decorator]
    @property
    def plant(self) -> dict[str, float]:
        """The linear plant α ẍ + ε ẋ = u the mapping was made for."""
        return {"alpha": self.alpha, "damping": self.damping}

    @field_serializer("poles", "zeros", "model_poles")
    def _pairs(self, values: list[complex]) -> list[list[float]]:
        """Complex numbers as [re, im] (JSON has none)."""
        return [[float(v.real), float(v.imag)] for v in values]


@dataclass(frozen=True)
class _Var:
    name: str
    lo: float
    hi: float
    log: bool


_YAW_VARS = (
    _Var("ang_p", 0.05, YAW_RANGES["ATC_ANG_YAW_P"][1], True),
    _Var("rat_p", *YAW_RANGES["ATC_RAT_YAW_P"], True),
    _Var("rat_i", *YAW_RANGES["ATC_RAT_YAW_I"], True),
    _Var("rat_d", *YAW_RANGES["ATC_RAT_YAW_D"], False),
)
_DEPTH_VARS = (
    _Var("pos_p", *DEPTH_RANGES_47["PSC_D_POS_P"], True),
    _Var("vel_p", *DEPTH_RANGES_47["PSC_D_VEL_P"], True),
    _Var("acc_p", *DEPTH_RANGES_47["PSC_D_ACC_P"], True),
    _Var("acc_i", 1e-4, DEPTH_RANGES_47["PSC_D_ACC_I"][1], True),
)


def _decode(vars_: tuple[_Var, ...], z: NDArray[np.float64]) -> list[float]:
    out = []
    for v, zi in zip(vars_, z, strict=True):
        zi = min(max(float(zi), 0.0), 1.0)
        out.append(float(v.lo * (v.hi / v.lo) ** zi if v.log else v.lo + (v.hi - v.lo) * zi))
    return out


def _encode(vars_: tuple[_Var, ...], x: list[float]) -> NDArray[np.float64]:
    z = []
    for v, xi in zip(vars_, x, strict=True):
        xi = min(max(xi, v.lo), v.hi)
        z.append(math.log(xi / v.lo) / math.log(v.hi / v.lo) if v.log else (xi - v.lo) / (v.hi - v.lo))
    return np.asarray(z, dtype=float)


def _poly_error(gains: Gains, alpha: float, damping: float, mf: ModelFunction) -> float:
    c = _char_poly(gains, alpha, damping)
    c3, c2, c1, c0 = (float(v) for v in c[-4:])
    if min(c3, c2, c1, c0) <= 0.0:
        return 1e6 + sum(max(0.0, -v) for v in (c3, c2, c1, c0))
    return ((math.log(c3 / c0) - math.log(mf.a3)) ** 2 + (math.log(c2 / c0) - math.log(mf.a2)) ** 2
            + (math.log(c1 / c0) - math.log(mf.a1)) ** 2)


def _in_range(gains: Gains) -> bool:
    if isinstance(gains, YawGains):
        vals = {"ATC_ANG_YAW_P": gains.ang_p, "ATC_RAT_YAW_P": gains.rat_p, "ATC_RAT_YAW_I": gains.rat_i,
                "ATC_RAT_YAW_D": gains.rat_d}
        ranges = YAW_RANGES
    else:
        vals = {"PSC_D_POS_P": gains.pos_p, "PSC_D_VEL_P": gains.vel_p, "PSC_D_ACC_P": gains.acc_p,
                "PSC_D_ACC_I": gains.acc_i}
        ranges = DEPTH_RANGES_47
    return all(ranges[k][0] - 1e-12 <= v <= ranges[k][1] + 1e-12 for k, v in vals.items())


def _with_tc(gains: YawGains, alpha: float, damping: float, mf: ModelFunction) -> tuple[YawGains, float]:
    """The ATC_INPUT_TC (0–1 s) whose prefilter pole best cancels a reference-path zero (smallest NISE)."""
    zeros = np.roots(np.trim_zeros(gains.controller(), "f"))
    candidates = {0.15, 1.0 / gains.ang_p if gains.ang_p > 0 else 0.15}
    for z in zeros:
        if abs(z.imag) < 1e-9 and z.real < 0.0:
            candidates.add(-1.0 / float(z.real))
    best: tuple[YawGains, float] | None = None
    for tc in sorted(candidates):
        g = YawGains(gains.ang_p, gains.rat_p, gains.rat_i, gains.rat_d, min(max(tc, 0.0), 1.0), gains.imax)
        nise = predicted_nise(g, alpha, damping, mf, n=600)[0]
        if best is None or nise < best[1]:
            best = (g, nise)
    assert best is not None
    return best


def _finish(gains: Gains, alpha: float, damping: float, mf: ModelFunction, shape: bool) -> tuple[Gains, float]:
    if isinstance(gains, YawGains) and shape:
        return _with_tc(gains, alpha, damping, mf)
    return gains, predicted_nise(gains, alpha, damping, mf, n=600)[0]


def _exact_family(axis: Axis, alpha: float, damping: float, mf: ModelFunction, shape: bool,
                  imax: float) -> list[tuple[Gains, float]]:
    """In-range exact solutions over a grid of the free (ẍ-feedback) gain, each with its predicted NISE."""
    found: list[tuple[Gains, float]] = []
    if axis == "yaw":
        lo, hi = YAW_RANGES["ATC_RAT_YAW_D"]
        for kd in np.linspace(lo, hi, 41):
            ki_ = (alpha + kd) / mf.a3
            for g in yaw_from_ipd(ki_, mf.a1 * ki_, mf.a2 * ki_ - damping, float(kd), imax=imax):
                if _in_range(g):
                    found.append(_finish(g, alpha, damping, mf, shape))
    else:
        lo, hi = DEPTH_RANGES_47["PSC_D_ACC_P"]
        for acc_p in np.geomspace(lo, hi, 41):
            pa = 2.0 * acc_p
            ki_ = (alpha + pa) / mf.a3
            for dg in depth_from_ipd(ki_, mf.a1 * ki_, mf.a2 * ki_ - damping, float(acc_p), acc_imax=imax):
                if _in_range(dg):
                    found.append(_finish(dg, alpha, damping, mf, shape))
    return found


def _least_squares(axis: Axis, alpha: float, damping: float, mf: ModelFunction, imax: float) -> Gains:
    """Bounded least squares on the log normalized characteristic polynomial; ties broken by NISE."""
    vars_ = _YAW_VARS if axis == "yaw" else _DEPTH_VARS

    def build(z: NDArray[np.float64]) -> Gains:
        x = _decode(vars_, z)
        if axis == "yaw":
            return YawGains(x[0], x[1], x[2], x[3], 0.15, imax)
        return DepthGains(x[0], x[1], x[2], x[3], 0.0, imax)

    def cost(z: NDArray[np.float64]) -> float:
        return _poly_error(build(z), alpha, damping, mf)

    defaults = ([6.0, 0.18, 0.018, 0.0] if axis == "yaw" else [3.0, 8.0, 0.05, 0.01])
    starts = [_encode(vars_, defaults)] + [np.full(4, f) for f in (0.1, 0.3, 0.5, 0.7, 0.9)]
    starts += [np.array([0.2, 0.8, 0.2, 1.0]), np.array([0.8, 0.2, 0.8, 0.0]), np.array([0.8, 0.8, 0.2, 1.0])]
    results = []
    for z0 in starts:
        res = optimize.minimize(cost, z0, method="L-BFGS-B", bounds=[(0.0, 1.0)] * 4,
                                options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 500})
        results.append((float(res.fun), np.clip(res.x, 0.0, 1.0)))
    best = min(r[0] for r in results)
    near = [z for f, z in results if f <= best + 1e-6 * max(1.0, best)]
    ranked = [(predicted_nise(build(z), alpha, damping, mf, n=600)[0], i) for i, z in enumerate(near)]
    return build(near[min(ranked)[1]])


def _bias_imax(axis: Axis, delta: float, era: Era) -> tuple[float, bool, str | None]:
    """IMAX (YawGains/DepthGains units) and whether it must be written to hold the bias δ̃."""
    if axis == "yaw":
        default, hi, need = YAW_DEFAULTS["ATC_RAT_YAW_IMAX"], YAW_RANGES["ATC_RAT_YAW_IMAX"][1], 1.25 * abs(delta)
        unit = "ATC_RAT_YAW_IMAX"
    else:  # the accel-I term is throttle; u = throttle_bi = 2·throttle
        default = DEPTH_DEFAULTS_46["PSC_ACCZ_IMAX"] * 0.001
        hi = DEPTH_RANGES_47["PSC_D_ACC_IMAX"][1]
        need = 1.25 * abs(delta) / 2.0
        unit = "PSC_ACCZ_IMAX" if era == "4.6" else "PSC_D_ACC_IMAX"
    if need <= default:
        return default, False, None
    value = min(need, hi)
    note = f"bias {delta:.4g} needs a larger integrator limit: {unit} raised"
    if need > hi:
        note += " to its maximum, which still cannot hold it (the vehicle will drift)"
    return value, True, note


def map_design(axis: Axis, design: IPDDesign, era: Era = "4.6", *, speed_ref: float = 0.0,
               shape: bool = True) -> ArduSubMapping:
    """Map an I-PD design (paper eqs. 10–14) to ArduSub's cascade gains for ``axis`` (see module docstring).

    Parameters
    ----------
    axis : {"yaw", "heave"}
    design : IPDDesign
        The design; its α̃, k̃_x, k̃_xx, δ̃ and model function are used (the I-PD gains themselves are what
        the model function asks of an I-PD and are re-derived here with the cascade's K_A).
    era : {"4.6", "4.7"}
        Parameter names and units of the depth controller.
    speed_ref : float
        Speed [rad/s or m/s] at which a quadratic drag is linearized (0 = small-signal).
    shape : bool
        Choose ATC_INPUT_TC to cancel a reference-path zero (yaw only); False keeps 0.15 s.

    Returns
    -------
    ArduSubMapping
        Never with a value outside the documented ranges.
    """
    mf = design.model
    alpha = float(design.alpha)
    eps = 0.0
    if design.structure in ("linear", "affine"):
        eps += float(design.k_lin)
    if design.structure in ("nonlinear", "affine"):
        eps += float(design.k_quad) * speed_ref
    notes: list[str] = []
    if design.k_nl > 0.0:
        notes.append(
            f"the |x'|x' channel (k_xx {design.k_nl:.4g}) has no ArduSub parameter: the plant is linearized at "
            f"|x'| = {speed_ref:g}; larger steps see extra quadratic damping"
        )
    imax, write_imax, imax_note = _bias_imax(axis, float(design.delta_ff), era)
    notes.append(f"bias {design.delta_ff:.4g} (command units) is left to the integrator as its steady level")
    if imax_note:
        notes.append(imax_note)

    family = _exact_family(axis, alpha, eps, mf, shape, imax)
    chosen: Gains
    if family:
        chosen, nise = min(family, key=lambda item: item[1])
        exact = True
        free = "ATC_RAT_YAW_D" if axis == "yaw" else "the acceleration P"
        criterion = (f"exact match of the model function's denominator; free choice ({free}) by the smallest "
                     "predicted NISE")
    else:
        chosen, nise = _finish(_least_squares(axis, alpha, eps, mf, imax), alpha, eps, mf, shape)
        exact = False
        criterion = ("no exact solution within the documented ranges: least squares on ln of the normalized "
                     "characteristic-polynomial coefficients over the range box, ties by predicted NISE")
        notes.append("poles differ from the model function's (no in-range exact cascade)")
    nise = predicted_nise(chosen, alpha, eps, mf)[0]
    params = chosen.to_params(imax=write_imax) if isinstance(chosen, YawGains) else chosen.to_params(
        era, imax=write_imax)
    _check_ranges(params)
    num, _ = closed_loop(chosen, alpha, eps)
    defaults: Gains = YawGains.from_params({}) if axis == "yaw" else DepthGains.from_params({}, "4.6")
    nise_def = predicted_nise(defaults, alpha, eps, mf)[0]
    ka = chosen.equivalent().KA
    target_ki = (alpha + ka) / mf.a3
    target = Equivalent(KI=target_ki, KP=mf.a1 * target_ki, KD=mf.a2 * target_ki - eps, KA=ka)
    if target.KD < 0.0:
        notes.append(f"the model function asks for K_D = {target.KD:.4g} < 0, which the cascade cannot give")
    return ArduSubMapping(
        axis=axis, era=era, gains=chosen, params=params, exact=exact, criterion=criterion, alpha=alpha,
        damping=eps, target=target, achieved=chosen.equivalent(),
        poles=[complex(p) for p in np.roots(_char_poly(chosen, alpha, eps))],
        zeros=[complex(z) for z in np.roots(num)] if len(num) > 1 else [],
        model_poles=[complex(p) for p in np.roots(list(mf.denominator))],
        poly_error=_poly_error(chosen, alpha, eps, mf), nise_predicted=nise, nise_defaults=nise_def,
        notes=tuple(notes),
    )


def _check_ranges(params: dict[str, float]) -> None:
    ranges = {**YAW_RANGES, **DEPTH_RANGES_46, **DEPTH_RANGES_47}
    for name, value in params.items():
        lo, hi = ranges[name]
        if not (lo - 1e-9 * max(1.0, abs(lo)) <= value <= hi + 1e-9 * max(1.0, abs(hi))) or not math.isfinite(value):
            raise DesignError(f"mapping produced {name} = {value!r} outside [{lo}, {hi}]")
