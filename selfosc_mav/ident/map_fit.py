"""Which thruster map the identified plant is expressed through: measured, declared by the profile, or linear.

The relay experiments see the map f only at their two levels ±C, through K(C) = (f(C) − f(−C))/(2C) and the
offset (f(C) + f(−C))/2 (:class:`~selfosc_mav.ident.actuator.ThrusterMap`). What they can tell:

* the exponent p: α̃ ∝ 1/K(C) ∝ C^(1−p) between two relay amplitudes (:mod:`selfosc_mav.ident.input_gain`);
* not the dead band d: past it f(C) = r·C^p whatever d is, so a relay whose amplitude clears the dead band
  never sees it (d matters to a controller that commands small values, not to the identified plant);
* the reverse ratio r only through the bias: it rescales K by (1 + r)/2 and adds an offset (1 − r)/2·C^p,
  which one experiment cannot tell from a constant bias δ. Two amplitudes can, if δ is the same in both
  (:func:`measure_reverse_ratio`): δ = K_i δ̃_i + m_i for both, one equation in r.

So p and r are taken from the experiments where they measure them, d (and r where they cannot) from the
vehicle profile's declared curve, else the documented defaults d = 0, r = 1. The force unit is the force at
full forward command (f(1) = 1): with p extrapolated from C ≈ 0.3 to 1, an exponent error Δp scales α by
C^(−Δp) (about 6 % per 0.05 at C = 0.3), so run-to-run stability needs a rule rather than the raw measured p
(and likewise r, which scales α by (1 + r)/2):

1. a declared curve the measurement agrees with (within :func:`exponent_tolerance`) is used as declared
   (the datasheet's curve over the whole range beats a two-point extrapolation);
2. without a declaration, a measured p within the tolerance of 1 (linear) or 2 (thrust ∝ u|u|, a propeller's
   thrust ∝ n² at a speed ∝ command) is taken as that law;
3. otherwise a measured p within the tolerance of the other law overrules the declaration (which keeps only
   its dead band), and the disagreement is said; a measured p near neither law leaves a declared curve as
   declared (a two-point extrapolation of disturbed α̃ is no evidence against the datasheet) and, without a
   declaration, is used as measured;
4. a well-determined measured r (std below :data:`REVERSE_MAX_STD`) replaces the declared (or default) one
   only if it agrees neither with it nor with a symmetric thruster (r = 1);
5. when the bias varied during the experiments (a current: the refinement kept a δ(t),
   :mod:`selfosc_mav.ident.bias`), neither is measured: the biases of the two experiments differ by the
   current, not by r, and the two-point exponent amplifies α̃'s error by 1/ln(C₂/C₁) (about 2 at C 0.25 and
   0.4: a 10 % error in α̃ moves p by 0.2). A declared curve is used as declared, else the law (linear or
   u|u|) nearest the measured p (issue 13: BlueROV2 under a 45 s current measured p 2.51 and r 1.34 for the
   T200's 2 and 0.8, α +32 %).

Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from selfosc_mav.enums import Structure
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.force_units import MappedRecord
from selfosc_mav.ident.input_gain import MIN_AMPLITUDE_RATIO, InputGain, input_gain

__all__ = [
    "EXPONENT_SIGMA",
    "EXPONENT_TOLERANCE",
    "LAWS",
    "REVERSE_MAX_STD",
    "REVERSE_TOLERANCE",
    "Biases",
    "ReverseRatio",
    "choose_map",
    "exponent_tolerance",
    "measure_exponent",
    "measure_reverse_ratio",
    "measured_biases",
]  # fmt: skip

#: An exponent agrees with a law or a declaration within this many of its standard deviations ...
EXPONENT_SIGMA = 3.0
#: ... or within this absolute tolerance, whichever is larger: the spread of the measured p over the recorded
#: firmware heave runs (1.9–2.0, traces README "Identification against the simulator's truth") and of the
#: simulator's noisy BlueROV2 runs, with margin.
EXPONENT_TOLERANCE = 0.25
#: The physical thrust laws a measured exponent snaps to (rule 2): linear, and thrust ∝ u|u|.
LAWS = (1.0, 2.0)
#: A measured reverse ratio is used only if its standard deviation is below this (else the declared or default
#: ratio stays) ...
REVERSE_MAX_STD = 0.1
#: ... and it agrees with the declared ratio, or with a symmetric thruster (1), within the larger of 3 σ and
#: this (ArduPilot's SITL submarine is symmetric to 5 %, traces README "Yaw plant in MANUAL").
REVERSE_TOLERANCE = 0.06
#: A measured ratio outside this range is not a thruster's (T200: 0.75–0.8; symmetric propellers 1) but a bias
#: that changed between the experiments (a drifting current): the declared or default ratio stays.
REVERSE_RANGE = (0.5, 1.5)


Biases = tuple[Sequence[float], Sequence[float], Sequence[float]]
"""Per experiment: relay amplitude C, command-unit bias δ̃ and its standard deviation."""


@dataclass(frozen=True)
class ReverseRatio:
    """The reverse ratio r the experiments' biases imply, with its standard deviation."""

    value: float
    std: float


def measure_reverse_ratio(amplitudes: Sequence[float], deltas: Sequence[float], delta_stds: Sequence[float],
                          exponent: float) -> ReverseRatio | None:
    """r from the biases δ̃ of two experiments at amplitudes C₁ ≠ C₂ (symmetric relays ±C), for exponent p.

    With a_i = C_i^(p−1) δ̃_i and b_i = C_i^p the force-unit bias of each is δ = (a_i + b_i)/2 + r (a_i − b_i)/2
    (K_i = C_i^(p−1)(1 + r)/2, m_i = C_i^p (1 − r)/2); equal biases give
    r = ((a₂ + b₂) − (a₁ + b₁)) / ((a₁ − b₁) − (a₂ − b₂)). None when the amplitudes are too close (the
    equation is then about r·0 = 0) or a value is not finite.
    """
    usable = [(c, d, s) for c, d, s in zip(amplitudes, deltas, delta_stds, strict=True)
              if c > 0.0 and math.isfinite(c) and math.isfinite(d) and math.isfinite(s)]
    if len(usable) < 2:
        return None
    (c1, d1, s1), (c2, d2, s2) = min(usable), max(usable)
    if c2 / c1 < MIN_AMPLITUDE_RATIO:
        return None
    a1, a2 = c1 ** (exponent - 1.0) * d1, c2 ** (exponent - 1.0) * d2
    b1, b2 = c1**exponent, c2**exponent
    denominator = (a1 - b1) - (a2 - b2)
    if abs(denominator) < 1e-12:
        return None
    r = ((a2 + b2) - (a1 + b1)) / denominator
    # ∂r/∂a₁ = (−1 − r)/D, ∂r/∂a₂ = (1 + r)/D
    std = abs(1.0 + r) / abs(denominator) * math.hypot(c1 ** (exponent - 1.0) * s1, c2 ** (exponent - 1.0) * s2)
    return ReverseRatio(value=r, std=std)


def measure_exponent(experiments: Sequence[MappedRecord]) -> InputGain | None:
    """The exponent p from the experiments' command-unit α̃ at their relay amplitudes (:func:`input_gain`).

    The per-experiment affine refinement is the α least biased by the drag structure (and by a thruster
    lag, which the describing function reads as inertia); the describing function's α where it is missing.
    """
    if len(experiments) < 2:
        return None
    if all(Structure.AFFINE in e.refined for e in experiments):
        alphas = [e.refined[Structure.AFFINE].alpha for e in experiments]
        stds = [e.refined[Structure.AFFINE].std.alpha for e in experiments]
    else:
        alphas = [e.estimates.alpha for e in experiments]
        stds = [e.estimates.alpha_std for e in experiments]
    return input_gain([e.relay_amplitude for e in experiments], alphas, stds)


def measured_biases(experiments: Sequence[MappedRecord]) -> Biases | None:
    """The experiments' command-unit biases δ̃ for the reverse ratio (:func:`measure_reverse_ratio`), of the
    per-experiment affine refinements as in :func:`measure_exponent`; None for a relay with an offset (the
    ratio's formula is for symmetric relays) or without those fits."""
    if len(experiments) < 2 or any(abs(sum(e.relay_levels)) > 1e-9 for e in experiments):
        return None
    if not all(Structure.AFFINE in e.refined for e in experiments):
        return None
    fits = [e.refined[Structure.AFFINE] for e in experiments]
    return [e.relay_amplitude for e in experiments], [f.delta for f in fits], [f.std.delta for f in fits]


def _reverse(measured: ReverseRatio | None, declared: float | None) -> tuple[float, str]:
    """The reverse ratio to use: the declared one (or 1) unless a well-determined measurement contradicts it."""
    base = declared if declared is not None else 1.0
    what = "declared" if declared is not None else "default"
    if measured is None:
        return base, f"reverse ratio {base:g} ({what}; not measured)"
    if not measured.std < REVERSE_MAX_STD or not REVERSE_RANGE[0] < measured.value < REVERSE_RANGE[1]:
        return base, (f"reverse ratio {base:g} ({what}; the biases give {measured.value:.2f} ± "
                      f"{measured.std:.2f}: too uncertain, or not a thruster's)")
    tolerance = max(EXPONENT_SIGMA * measured.std, REVERSE_TOLERANCE)
    for candidate, name in ((base, what), (1.0, "symmetric")):
        if abs(measured.value - candidate) <= tolerance:
            return candidate, (f"reverse ratio {candidate:g} ({name}; the biases of the two amplitudes give "
                               f"{measured.value:.2f} ± {measured.std:.2f})")
    return measured.value, (f"reverse ratio {measured.value:.2f} ± {measured.std:.2f} from the biases of the two "
                            f"amplitudes (not the {what} {base:g})")


def exponent_tolerance(gain: InputGain) -> float:
    """How far the measured p may lie from a law or a declaration and still agree with it."""
    std = gain.exponent_std if gain.exponent_std is not None and math.isfinite(gain.exponent_std) else 0.0
    return max(EXPONENT_SIGMA * std, EXPONENT_TOLERANCE)


def _measured(gain: InputGain) -> str:
    std = f" ± {gain.exponent_std:.2f}" if gain.exponent_std is not None else ""
    return (f"thrust ∝ |u|^{gain.exponent:.2f}{std} (α̃ {gain.alphas[0]:.4g} at C {gain.amplitudes[0]:.3g}, "
            f"{gain.alphas[1]:.4g} at C {gain.amplitudes[1]:.3g})")


def choose_map(gain: InputGain | None, declared: ThrusterMap | None,
               biases: Biases | None = None, *, bias_varied: bool = False) -> tuple[ThrusterMap, str]:
    """The thruster map of the rules in the module docstring, and why (with the numbers).

    Parameters
    ----------
    gain : InputGain or None
        The exponent measured from two relay amplitudes (None: the experiments cannot tell).
    declared : ThrusterMap or None
        The curve the vehicle profile declares (None: none declared).
    biases : (amplitudes, deltas, delta_stds), optional
        The experiments' command-unit biases, for the reverse ratio (:func:`measure_reverse_ratio`).
    bias_varied : bool
        Whether a fit of the experiments kept a varying bias δ(t) (rule 5).
    """
    if bias_varied and gain is not None:
        return _under_current(gain, declared)
    chosen, why = _exponent(gain, declared)
    if gain is None or biases is None:
        return chosen, why
    measured = measure_reverse_ratio(*biases, exponent=chosen.exponent)
    r, r_why = _reverse(measured, declared.reverse_ratio if declared is not None else None)
    if r != chosen.reverse_ratio:
        chosen = chosen.model_copy(update={"reverse_ratio": r, "source": "identified"})
    return chosen, f"{why}; {r_why}"


def _declared(curve: ThrusterMap) -> str:
    """How a declared curve is named in the map's reason."""
    return (f"the profile's thruster curve (p {curve.exponent:g}, dead band {curve.dead_band:.3g}, "
            f"reverse {curve.reverse_ratio:g})")


def _nearest_law(exponent: float) -> float:
    """The law of :data:`LAWS` (linear or u|u|) nearest a measured exponent."""
    return min(LAWS, key=lambda p: abs(exponent - p))


def _exponent(gain: InputGain | None, declared: ThrusterMap | None) -> tuple[ThrusterMap, str]:
    """Rules 1–3 of the module docstring."""
    if gain is None:
        if declared is not None:
            return declared, f"{_declared(declared)}; the experiments cannot measure it (one relay amplitude)"
        return ThrusterMap(), "assumed linear: the experiments cannot measure the map (one relay amplitude)"
    tolerance = exponent_tolerance(gain)
    measured = _measured(gain)
    if declared is not None and abs(gain.exponent - declared.exponent) <= tolerance:
        return declared, f"{_declared(declared)}: the experiments agree, {measured}"
    base = ThrusterMap() if declared is None else declared
    contradiction = "" if declared is None else f", not the profile's p {declared.exponent:g}"
    dead_band = ("no dead band declared (0 assumed: the relay cannot see one)" if declared is None else
                 "the profile's dead band is kept")
    law = _nearest_law(gain.exponent)
    if abs(gain.exponent - law) <= tolerance:
        what = "linear" if law == 1.0 else "thrust ∝ u|u|"
        return base.model_copy(update={"exponent": law, "source": "identified"}), (
            f"{what} (p {law:g}): {measured}{contradiction}; {dead_band}")
    if declared is not None:
        # only another law overrules the datasheet: a number between (or beyond) the laws is what a two-point
        # extrapolation of disturbed α̃ gives (benchmarks/accuracy.py --preset full, BlueROV2 yaw with its T200s:
        # p 1.46–1.63 and 2.96 measured, α +75 to +100 % and −68 % with them)
        return declared, (f"{_declared(declared)}: the experiments measure {measured}, neither linear nor u|u| "
                          f"(beyond ±{tolerance:.2f}), which does not overrule it")
    exponent = min(max(gain.exponent, 0.2), 4.0)
    return base.model_copy(update={"exponent": exponent, "source": "identified"}), (
        f"{measured}{contradiction}, neither linear nor u|u| (beyond ±{tolerance:.2f}): p {exponent:.2f} is used; "
        f"{dead_band}")


def _under_current(gain: InputGain, declared: ThrusterMap | None) -> tuple[ThrusterMap, str]:
    """Rule 5: the map when the bias varied during the experiments."""
    why = (f"the bias varied during the experiments (a current), so their α̃ and biases do not measure the map "
           f"({_measured(gain)}; the reverse ratio is not measured)")
    if declared is not None:
        return declared, f"{_declared(declared)}: {why}"
    law = _nearest_law(gain.exponent)
    if law == 1.0:
        return ThrusterMap(), f"assumed linear, the law nearest the measured p: {why}"
    return ThrusterMap().model_copy(update={"exponent": law, "source": "identified"}), (
        f"thrust ∝ u|u| (p {law:g}), the law nearest the measured p: {why}; no dead band declared (0 assumed)")
