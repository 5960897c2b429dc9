"""ω0 of the model function chosen for the identified plant (profile ``omega0_rad_s = "auto"``, ``--omega0 auto``).

The fastest model function G_m (paper eq. 10) the plant supports, under three limits:

* **Saturation** — on the verification step the closed loop that follows G_m asks the force
  f(t) = α̃ ẍ_m + k̃_x ẋ_m + k̃_xx|ẋ_m|ẋ_m + δ̃ (the identified plant along the model response x_m; with a
  thruster map in its force units). Its peak in each direction must stay within :data:`FORCE_SHARE` of what
  the thrusters give at full command through the map (forward f(1), reverse −f(−1)): no saturation, with room
  for the identification errors the stability analysis allows. The model response scales as
  x_m(t) = s·g(ω0 t), so the trace is computed once per family and scaled.
* **Stability with margin** — the deciding condition of §3.3 (:mod:`selfosc_mav.design.stability`) with
  :data:`STABILITY_MARGIN`: for a linear controller (23)/(24) k̃_x/α̃ · margin ≤ the bound (the bound grows
  with ω0: a slow model function fails it, as ω0 = 1 did on the firmware's yaw); for a rate condition
  (27)/(28)/(19) the derivative-channel limit must exceed margin × the peak |ẋ_m| of the step (else the
  limiter cuts the compensation during it). Condition (20) does not depend on ω0.
* **Delay** — ω0·τ ≤ :data:`DELAY_PHASE_RAD`, τ the loop delay measured in the experiments (transport +
  sampling + the thrusters' lag): the phase the delay adds at ω0. On the simulator's BlueROV2 Heavy
  (τ ≈ 0.12 s, compensated I-PD, lock-step) the step's NISE was 0.3 % at ω0·τ = 0.36, 0.8 % at 0.48, 2.2 % at
  0.6 and 24 % at 0.72 (the loop nears instability): 0.3 keeps a factor 2 from that edge.

Searched on a log grid over [:data:`OMEGA0_AUTO_MIN_RAD_S`, :data:`OMEGA0_AUTO_MAX_RAD_S`], refined by
bisection at the edge; the result names the limit that stops it. Also :func:`advise_hysteresis`: the relay's
hysteresis from the measured noise.

**Stock ArduSub** (:func:`cascade_candidates`, :func:`choose_by_cascade`). The firmware's cascade is not an I-PD:
how closely it can follow a model function depends on ω0 in a way the three limits above do not see (the
sqrt controller, the input shaping, four gains for three coefficients, the u|u| thrusters behind a linear
mixer). The cascade simulation (:mod:`selfosc_mav.design.ardusub_cascade`) predicts the verification step's
NISE for any model function, so a few candidates are simulated — the profile's ω0, the automatic choice above
(the ceiling of the limits) and points between and just below them — and the fastest whose prediction is within
:data:`CASCADE_NISE_MARGIN` (absolute) or :data:`CASCADE_NISE_MARGIN_SHARE` (relative) of the best is taken.
Measured on the bundled simulator (benchmarks/README.md, "cascade.py"): the BlueROV2 Heavy's yaw follows
ω0 1 at 29 % but the automatic 2.43 at 3.7 %, while the recorded SITL vehicle's yaw follows ω0 1 at 1.5 % and
its automatic choice at 5.1 %: neither end is right for both, the prediction ranks them as measured. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy.linalg import expm

from selfosc_mav.design.model_function import ModelFunction, model_function
from selfosc_mav.design.stability import ErrorBounds, check_stability
from selfosc_mav.enums import Omega0Limit, Structure
from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.actuator import ThrusterMap

__all__ = [
    "HysteresisAdvice",
    "Omega0Choice",
    "Omega0Limit",
    "advise_hysteresis",
    "cascade_candidates",
    "choose_by_cascade",
    "choose_omega0",
    "loop_delay_s",
    "step_forces",
]

#: Share of the available force the verification step may ask at its peak.
FORCE_SHARE = 0.8
#: Factor between the condition's bound and what the design needs of it (see the module docstring).
STABILITY_MARGIN = 1.5
#: Largest phase the loop delay may add at ω0 [rad] (ω0·τ ≤ this; module docstring for the measurement).
DELAY_PHASE_RAD = 0.3
#: Range searched [rad/s]: above 10 rad/s no underwater vehicle's thrusters follow a hold loop.
OMEGA0_AUTO_MIN_RAD_S = 0.05
OMEGA0_AUTO_MAX_RAD_S = 10.0
#: Hysteresis advised per standard deviation of the measurement noise (4-6 σ: a noise spike of that size
#: switching the relay early is rarer than once in 10⁴ samples).
HYSTERESIS_PER_SIGMA = 5.0
#: Stock ArduSub: a faster candidate is taken while its predicted NISE is within this (absolute) of the best, or
#: within :data:`CASCADE_NISE_MARGIN_SHARE` of it: a faster hold rejects disturbances sooner, and differences of
#: this size are within the prediction's error on the simulator (predicted 2.35 %, measured 3.65 %).
CASCADE_NISE_MARGIN = 0.005
CASCADE_NISE_MARGIN_SHARE = 0.25
#: Candidates between the slower and the faster of (profile, automatic), both included; and one this factor below
#: the slower ("around": a slower model function the cascade may follow better, if the stability margin allows).
CASCADE_POINTS = 4
CASCADE_BELOW = 0.8
#: Without a profile ω0 (``auto``), the slowest candidate is the automatic ceiling over this factor.
CASCADE_AUTO_SPAN = 2.5
_GRID_POINTS = 240
_SPAN = 30.0  # ω0·t of the unit trace: the 3rd-order families have settled well before


class Omega0Choice(BaseModel):
    """The ω0 chosen for the identified plant and why (module docstring).

    Attributes
    ----------
    omega0_rad_s : float
        The chosen ω0 [rad/s].
    limited_by : Omega0Limit
        The limit a faster ω0 would break (``range``: the top of the search range).
    feasible : bool
        All three limits hold at the chosen ω0 (False: the least bad choice, ``reason`` says which fails).
    reason : str
        One sentence for the report.
    saturation_max_rad_s, delay_max_rad_s : float or None
        The largest ω0 each of these limits allows alone (None: not limiting within the range).
    stability_min_rad_s, stability_max_rad_s : float or None
        The range the stability condition with margin allows (None: unbounded within the search range).
    peak_force : tuple of (float, float)
        Peak forward and reverse force of the step at the chosen ω0 (normalized force; ≥ 0 each).
    available_force : tuple of (float, float)
        Forward and reverse force at full command through the map.
    loop_delay_s : float
        τ the delay limit used [s].
    step : float
        The verification step, signed, in x (rad or m, up positive).
    candidates : tuple of (float, float)
        Stock ArduSub (:func:`choose_by_cascade`): each candidate ω0 [rad/s] with its predicted verification NISE
        on the simulated firmware cascade; empty otherwise.
    ceiling_rad_s : float or None
        Stock ArduSub: the automatic choice of the three limits (:func:`choose_omega0`), whose ``limited_by`` and
        reason are kept in ``ceiling_reason``.
    """

    model_config = ConfigDict(frozen=True)

    omega0_rad_s: float
    limited_by: Omega0Limit
    feasible: bool
    reason: str
    saturation_max_rad_s: float | None
    delay_max_rad_s: float | None
    stability_min_rad_s: float | None
    stability_max_rad_s: float | None
    peak_force: tuple[float, float]
    available_force: tuple[float, float]
    loop_delay_s: float
    step: float
    candidates: tuple[tuple[float, float], ...] = ()
    ceiling_rad_s: float | None = None
    ceiling_reason: str | None = None


@lru_cache(maxsize=8)
def _unit_trace(kind: str, norm: str) -> tuple[np.ndarray, np.ndarray]:
    """(g'(τ), g''(τ)) of the ω0 = 1 model function's unit step response on a grid of τ = ω0 t."""
    mf = model_function(kind, 1.0, norm or "phase")
    a3, a2, a1 = mf.a3, mf.a2, mf.a1
    # companion form with the state (g, g', g''): a3 g''' + a2 g'' + a1 g' + g = 1
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0 / a3, -a1 / a3, -a2 / a3]])
    dt = _SPAN / 3000.0
    phi = expm(np.block([[a, np.array([[0.0], [0.0], [1.0 / a3]])], [np.zeros((1, 4))]]) * dt)
    state = np.zeros(4)
    state[3] = 1.0
    rows = np.empty((3001, 2))
    for k in range(3001):
        rows[k] = state[1], state[2]
        state = phi @ state
    return rows[:, 0].copy(), rows[:, 1].copy()


def step_forces(
    alpha: float, k_lin: float, k_quad: float, delta: float, mf: ModelFunction, step: float
) -> tuple[float, float]:
    """Peak forward and reverse force (both ≥ 0) the plant asks along the model response to ``step``.

    f = α ẍ_m + k_x ẋ_m + k_xx|ẋ_m|ẋ_m + δ with x_m = s·g(ω0 t) (module docstring); force units of the plant.
    """
    d1, d2 = _unit_trace(mf.kind, mf.norm)
    w = mf.omega0_rad_s
    v = step * w * d1
    f = alpha * step * w * w * d2 + k_lin * v + k_quad * np.abs(v) * v + delta
    return max(float(f.max()), 0.0), max(float(-f.min()), 0.0)


def _peak_rate(mf: ModelFunction, step: float) -> float:
    d1, _ = _unit_trace(mf.kind, mf.norm)
    return abs(step) * mf.omega0_rad_s * float(np.abs(d1).max())


def choose_omega0(
    alpha: float, k_lin: float, k_quad: float, delta: float, structure: Structure, kind: str, step: float, *,
    actuator: ThrusterMap | None = None, loop_delay_s: float = 0.0, bounds: ErrorBounds | None = None,
    controller: Structure | None = None,
) -> Omega0Choice:  # fmt: skip
    """The fastest ω0 within the saturation, stability and delay limits (module docstring).

    Parameters
    ----------
    alpha, k_lin, k_quad, delta : float
        The identified plant (eqs. 1, 2, 15), in the map's force units when ``actuator`` is given.
    structure : Structure
        The model structure the design assumes (its drag terms are the ones used).
    kind : {"bessel", "butterworth"}
        The model function family.
    step : float
        The verification step in x, signed (rad, or m up positive: a depth step down is negative).
    actuator : ThrusterMap, optional
        The thruster map (None: linear, force = command, ±1).
    loop_delay_s : float
        Measured loop delay τ [s] (0: no delay limit).
    bounds : ErrorBounds, optional
        Identification error bounds of the stability analysis (default 0.2, 0.1).
    controller : Structure, optional
        Controller type (default: the structure, as :func:`~selfosc_mav.design.ipd.design_ipd`).

    Raises
    ------
    ConfigError
        α ≤ 0, a zero step, a negative delay or a non-finite input, each named.
    """
    for name, value in (("alpha", alpha), ("k_lin", k_lin), ("k_quad", k_quad), ("delta", delta), ("step", step),
                        ("loop_delay_s", loop_delay_s)):  # fmt: skip
        if not math.isfinite(value):
            raise ConfigError(f"choose_omega0: {name} must be finite, got {value!r}")
    if alpha <= 0.0 or step == 0.0 or loop_delay_s < 0.0:
        raise ConfigError(
            f"choose_omega0 needs alpha > 0 ({alpha!r}), a step != 0 ({step!r}) and a delay >= 0 ({loop_delay_s!r})"
        )
    structure = Structure(structure)
    controller = Structure(controller) if controller is not None else structure
    bounds = bounds or ErrorBounds()
    kx = k_lin if structure != Structure.NONLINEAR else 0.0
    kxx = k_quad if structure != Structure.LINEAR else 0.0
    amap = actuator if actuator is not None else ThrusterMap()
    available = (amap.force(1.0), -amap.force(-1.0))

    def saturation_ok(w: float) -> bool:
        fwd, rev = step_forces(alpha, kx, kxx, delta, model_function(kind, w), step)
        return fwd <= FORCE_SHARE * available[0] and rev <= FORCE_SHARE * available[1]

    def stability_ok(w: float) -> bool:
        mf = model_function(kind, w)
        chk = check_stability(structure, controller, alpha, kx, max(kxx, 1e-12), mf, bounds)
        if not chk.condition20_ok:
            return False
        if chk.lhs is not None:
            return chk.lhs * STABILITY_MARGIN <= chk.rhs
        return chk.rhs > 0.0 and chk.rhs >= STABILITY_MARGIN * _peak_rate(mf, step)

    delay_max = DELAY_PHASE_RAD / loop_delay_s if loop_delay_s > 0.0 else None

    def delay_ok(w: float) -> bool:
        return delay_max is None or w <= delay_max

    checks = {Omega0Limit.SATURATION: saturation_ok, Omega0Limit.STABILITY: stability_ok, Omega0Limit.DELAY: delay_ok}
    grid = np.geomspace(OMEGA0_AUTO_MIN_RAD_S, OMEGA0_AUTO_MAX_RAD_S, _GRID_POINTS)
    table = {limit: np.array([check(float(w)) for w in grid]) for limit, check in checks.items()}
    hard = table[Omega0Limit.SATURATION] & table[Omega0Limit.DELAY]
    ok = hard & table[Omega0Limit.STABILITY]
    feasible = bool(ok.any())
    # the limits a choice must keep: all three; without a stable choice the force and the delay (a design the
    # stability check then rejects, said in the reason); without even those, the slowest ω0 searched
    kept = list(checks) if feasible else [Omega0Limit.SATURATION, Omega0Limit.DELAY]

    def all_ok(w: float) -> bool:
        return all(checks[limit](w) for limit in kept)

    candidates = np.flatnonzero(ok if feasible else hard)
    if candidates.size == 0:
        omega0 = float(grid[0])
        limited_by = Omega0Limit.SATURATION if not table[Omega0Limit.SATURATION][0] else Omega0Limit.DELAY
    elif candidates[-1] == len(grid) - 1:
        omega0, limited_by = float(grid[-1]), Omega0Limit.RANGE
    else:
        i = int(candidates[-1])
        lo, hi = float(grid[i]), float(grid[i + 1])
        limited_by = next(limit for limit in kept if not checks[limit](hi))
        for _ in range(40):  # bisection on the edge between the grid points
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if all_ok(mid) else (lo, mid)
        omega0 = lo
    sat = table[Omega0Limit.SATURATION]
    stab = np.flatnonzero(table[Omega0Limit.STABILITY])
    sat_max = None if sat.all() else (float(grid[np.flatnonzero(sat)[-1]]) if sat.any() else 0.0)
    stab_min = None if stab.size == 0 or stab[0] == 0 else float(grid[stab[0]])
    stab_max = None if stab.size == 0 or stab[-1] == len(grid) - 1 else float(grid[stab[-1]])
    peak = step_forces(alpha, kx, kxx, delta, model_function(kind, omega0), step)
    reason = _reason(
        omega0,
        limited_by,
        feasible and all_ok(omega0),
        peak,
        available,
        loop_delay_s,
        stab_min,
        stab_max,
        hard_ok=bool(hard.any()),
    )
    feasible = feasible and all_ok(omega0)
    return Omega0Choice(omega0_rad_s=omega0, limited_by=limited_by, feasible=feasible, reason=reason,
                        saturation_max_rad_s=sat_max, delay_max_rad_s=delay_max, stability_min_rad_s=stab_min,
                        stability_max_rad_s=stab_max, peak_force=peak, available_force=available,
                        loop_delay_s=loop_delay_s, step=step)  # fmt: skip


def _reason(
    omega0: float,
    limited_by: Omega0Limit,
    feasible: bool,
    peak: tuple[float, float],
    available: tuple[float, float],
    delay_s: float,
    stab_min: float | None,
    stab_max: float | None,
    *,
    hard_ok: bool,
) -> str:
    head = f"omega0 {omega0:.3g} rad/s chosen automatically"
    why = {
        Omega0Limit.SATURATION: f"limited by saturation: the verification step's peak force {max(peak):.3g} reaches "
        f"{FORCE_SHARE:.0%} of the thrusters' {available[0]:.3g} forward / {available[1]:.3g} "
        "reverse",
        Omega0Limit.STABILITY: f"limited by the stability condition's margin ({STABILITY_MARGIN:g}x; allowed range "
        f"{stab_min or 0:.3g}..{stab_max or math.inf:.3g} rad/s)",
        Omega0Limit.DELAY: f"limited by the loop delay: omega0 * {delay_s * 1000:.0f} ms <= {DELAY_PHASE_RAD:g} rad",
        Omega0Limit.RANGE: f"at the top of the searched range ({OMEGA0_AUTO_MAX_RAD_S:g} rad/s)",
    }[limited_by]
    if not hard_ok:
        why += (
            f"; even the slowest omega0 searched ({OMEGA0_AUTO_MIN_RAD_S:g} rad/s) breaks it: the step is too "
            "large for the thrusters (or the delay too long), pass --omega0 or a smaller --verify-step"
        )
    elif not feasible:
        why += (
            f"; no omega0 meets the stability condition with its margin ({STABILITY_MARGIN:g}x) within the "
            "force and the delay limits: the fastest that keeps to those two is used"
        )
    return f"{head}, {why}"


def cascade_candidates(ceiling: Omega0Choice, profile_rad_s: float | None) -> list[float]:
    """The ω0 to simulate on the stock ArduSub cascade, ascending [rad/s] (module docstring).

    ``ceiling``: :func:`choose_omega0`'s choice (the fastest the three limits allow); ``profile_rad_s``: the
    profile's ω0 (None for ``auto``). :data:`CASCADE_POINTS` log-spaced from the slower to the faster of the two
    (from ceiling/:data:`CASCADE_AUTO_SPAN` without a profile ω0), and one :data:`CASCADE_BELOW` times the slowest
    when the stability condition's margin allows it there. The profile's ω0 is kept even above the ceiling: the
    user declared it, and the simulation (which has the delay and the saturation in it) judges it.
    """
    top = ceiling.omega0_rad_s
    lo, hi = (top / CASCADE_AUTO_SPAN, top) if profile_rad_s is None else sorted((profile_rad_s, top))
    points = [float(w) for w in np.geomspace(lo, hi, CASCADE_POINTS)] if hi > lo * 1.01 else [lo]
    below = CASCADE_BELOW * lo
    if below >= OMEGA0_AUTO_MIN_RAD_S and (ceiling.stability_min_rad_s is None or below >= ceiling.stability_min_rad_s):
        points.insert(0, below)
    return points


def choose_by_cascade(
    ceiling: Omega0Choice, predicted: list[tuple[float, float]], profile_rad_s: float | None, *,
    peak_force: Callable[[float], tuple[float, float]] | None = None,
) -> Omega0Choice:  # fmt: skip
    """The candidate the simulated cascade follows best, or the fastest within the margin of the best.

    Parameters
    ----------
    ceiling : Omega0Choice
        :func:`choose_omega0`'s choice (kept as ``ceiling_rad_s`` / ``ceiling_reason``).
    predicted : list of (float, float)
        Each candidate ω0 [rad/s] with its predicted verification NISE (∞: the simulated step diverged).
    profile_rad_s : float or None
        The profile's ω0 (None: ``auto``), named in the reason.
    peak_force : callable, optional
        The step's peak forces at an ω0 (:func:`step_forces` of the plant); default: the ceiling's.

    Raises
    ------
    ConfigError
        No candidates.
    """
    if not predicted:
        raise ConfigError("choose_by_cascade needs at least one candidate")
    ranked = sorted(predicted)
    finite = [nise for _, nise in ranked if math.isfinite(nise)]
    margin = 0.0
    if finite:
        best = min(finite)
        margin = max(CASCADE_NISE_MARGIN, CASCADE_NISE_MARGIN_SHARE * best)
        omega0, nise = max((w, n) for w, n in ranked if n <= best + margin)
    else:  # every simulated step diverged: the limits' own choice, said so
        best = math.inf
        omega0, nise = ceiling.omega0_rad_s, math.inf
    shown = ", ".join(f"{w:.3g} -> {n:.1%}" for w, n in ranked)
    if profile_rad_s is not None and math.isclose(omega0, profile_rad_s):
        source = "the profile's"
    elif math.isclose(omega0, ceiling.omega0_rad_s):
        source = "the limits' ceiling"
    else:
        source = "a candidate"
    if math.isfinite(nise):
        why = f"omega0 {omega0:.3g} rad/s ({source}) chosen on the simulated ArduSub cascade: predicted NISE {nise:.1%}"
        if nise != best:
            why += f", within {margin:.1%} of the best {best:.1%} and faster"
    else:
        why = f"omega0 {omega0:.3g} rad/s: every simulated ArduSub cascade step diverged, the limits' ceiling is kept"
    profile = f"profile {profile_rad_s:.3g}" if profile_rad_s is not None else "profile auto"
    reason = f"{why} (candidates omega0 -> NISE: {shown}; {profile}; ceiling: {ceiling.reason})"
    peak = peak_force(omega0) if peak_force is not None and math.isfinite(omega0) else ceiling.peak_force
    return ceiling.model_copy(update={
        "omega0_rad_s": omega0, "limited_by": Omega0Limit.CASCADE,
        "feasible": ceiling.feasible and omega0 <= ceiling.omega0_rad_s * (1.0 + 1e-9), "reason": reason,
        "peak_force": peak, "candidates": tuple(ranked), "ceiling_rad_s": ceiling.omega0_rad_s,
        "ceiling_reason": ceiling.reason,
    })  # fmt: skip


def loop_delay_s(delay_s: float, sampling_s: float | None, transport_s: float | None, lag_s: float) -> float:
    """The loop delay τ for the delay limit from an experiment's measurements [s].

    ``delay_s`` is what the estimates were rotated by: sampling + transport + the phase atan(ωT_a)/ω of a fitted
    thruster lag at the limit cycle's ω. With a fitted transport delay τ = sampling + transport + T_a (the lag
    counted once, as the delay it is at low frequency); without one, ``delay_s`` + T_a.
    """
    if transport_s is not None:
        return (sampling_s or 0.0) + transport_s + lag_s
    return delay_s + lag_s


class HysteresisAdvice(BaseModel):
    """The relay hysteresis the measured noise calls for (:func:`advise_hysteresis`)."""

    model_config = ConfigDict(frozen=True)

    noise_std: float
    """Standard deviation of the measurement noise (units of x)."""
    minimum: float
    """:data:`HYSTERESIS_PER_SIGMA` × the noise (units of x)."""
    used: float | None
    ok: bool | None
    """The hysteresis used is at least the minimum (None when none was given)."""
    note: str


def advise_hysteresis(
    noise_std: float, used: float | None = None, unit_per_si: float = 1.0, unit: str = ""
) -> HysteresisAdvice:
    """Hysteresis of at least :data:`HYSTERESIS_PER_SIGMA` σ of the measurement noise, and a note.

    ``noise_std`` and ``used`` in SI units of x (rad or m); ``unit_per_si`` and ``unit`` only shape the note
    (e.g. 180/π and "deg"). The noise is e.g. the rms residual of the output-error fit, which is the
    measurement noise where the model fits.
    """
    if not math.isfinite(noise_std) or noise_std < 0.0:
        raise ConfigError(f"advise_hysteresis: noise_std must be a finite number >= 0, got {noise_std!r}")
    minimum = HYSTERESIS_PER_SIGMA * noise_std
    ok = None if used is None else used >= minimum
    shown = f"{minimum * unit_per_si:.3g}{unit}"
    note = (
        f"hysteresis: at least {HYSTERESIS_PER_SIGMA:g} sigma of the measured noise "
        f"({noise_std * unit_per_si:.3g}{unit}) = {shown}"
    )
    if used is not None:
        note += (f"; the {used * unit_per_si:.3g}{unit} used is " + ("enough" if ok else
                 "too small: noise can switch the relay early and bias the estimates"))  # fmt: skip
    return HysteresisAdvice(noise_std=noise_std, minimum=minimum, used=used, ok=ok, note=note)
