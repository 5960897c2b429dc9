"""Model functions G_m(s) = 1/(a3 s³ + a2 s² + a1 s + 1) for the I-PD design (paper section 3, eq. 10).

Two families of 3rd order with characteristic frequency ω0:

* ``"butterworth"``: s³ + 2s² + 2s + 1 in s/ω0, i.e. a1 = 2/ω0, a2 = 2/ω0², a3 = 1/ω0³.
* ``"bessel"``: the 3rd-order Bessel polynomial normalized like scipy's ``norm='phase'`` (MATLAB's
  ``besself``): the phase response is that of the delay-normalized filter shifted so that its asymptotes
  meet the Butterworth ones at ω0. This is the normalization that reproduces the paper's printed stability
  numbers (3.78 < 17.84, 1.61 < 9.5153, |ψ̇| < 13.4); ``bessel_norm="delay"`` (group delay 1/ω0) and
  ``"mag"`` (−3 dB at ω0) are available for comparison.

For both families a3/(a1·a2), the bound of condition (20), is independent of ω0: 1/4 for Butterworth and
1/6 for Bessel, as the paper states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from selfosc_mav.errors import ConfigError

__all__ = ["MODEL_KINDS", "BesselNorm", "ModelFunction", "ModelKind", "model_function"]

ModelKind = Literal["bessel", "butterworth"]
BesselNorm = Literal["phase", "delay", "mag"]
MODEL_KINDS: tuple[str, ...] = ("bessel", "butterworth")


@lru_cache(maxsize=8)
def _bessel_prototype(norm: str) -> tuple[float, float, float]:
    """(c1, c2, c3) of the ω0 = 1 Bessel denominator c3 s³ + c2 s² + c1 s + 1."""
    _, den = signal.bessel(3, 1.0, btype="low", analog=True, output="ba", norm=norm)
    den = np.asarray(den, dtype=float) / float(den[-1])
    return float(den[2]), float(den[1]), float(den[0])


@dataclass(frozen=True)
class ModelFunction:
    """A 3rd-order model function G_m(s) = 1/(a3 s³ + a2 s² + a1 s + 1).

    Attributes
    ----------
    kind : str
        ``"bessel"`` or ``"butterworth"``.
    omega0_rad_s : float
        Characteristic frequency ω0 [rad/s].
    a1 : float
        Coefficient of s [s].
    a2 : float
        Coefficient of s² [s²].
    a3 : float
        Coefficient of s³ [s³].
    norm : str
        Bessel normalization (``"phase"`` unless asked otherwise; ``""`` for Butterworth).
    """

    kind: str
    omega0_rad_s: float
    a1: float
    a2: float
    a3: float
    norm: str = ""

    @property
    def denominator(self) -> tuple[float, float, float, float]:
        """(a3, a2, a1, 1): denominator coefficients, highest power first (scipy.signal order)."""
        return (self.a3, self.a2, self.a1, 1.0)

    @property
    def condition20_bound(self) -> float:
        """a3/(a1·a2): the bound α̃/α must exceed by condition (20)."""
        return self.a3 / (self.a1 * self.a2)

    def step_response(self, time_s: ArrayLike) -> NDArray[np.float64]:
        """Unit step response of G_m at the given times [s] (from rest at t = 0).

        The times may be irregular (vehicle telemetry is): the response is computed exactly on a uniform grid
        fine against 1/ω0 and interpolated.
        """
        t = np.asarray(time_s, dtype=float)
        if t.size == 0:
            return np.zeros(0)
        if np.any(t < 0):
            raise ValueError("step_response needs times >= 0")
        step = min(0.01 / self.omega0_rad_s, float(t.max()) / 10.0 or 1.0)
        grid = np.arange(0.0, float(t.max()) + 2 * step, step)
        _, y = signal.step(signal.lti([1.0], list(self.denominator)), T=grid)
        return np.asarray(np.interp(t, grid, y), dtype=float)


def model_function(kind: str, omega0_rad_s: float, bessel_norm: str = "phase") -> ModelFunction:
    """Build a 3rd-order model function.

    Parameters
    ----------
    kind : {"bessel", "butterworth"}
        Filter family.
    omega0_rad_s : float
        Characteristic frequency ω0 [rad/s], > 0.
    bessel_norm : {"phase", "delay", "mag"}
        Normalization of the Bessel polynomial (ignored for Butterworth). ``"phase"`` is the paper's.

    Returns
    -------
    ModelFunction

    Raises
    ------
    ConfigError
        Unknown kind or normalization, or ω0 not a finite positive number.
    """
    if not isinstance(omega0_rad_s, (int, float)) or not math.isfinite(omega0_rad_s) or omega0_rad_s <= 0.0:
        raise ConfigError(f"model function omega0 must be a finite number > 0 rad/s, got {omega0_rad_s!r}")
    w = float(omega0_rad_s)
    if kind == "butterworth":
        return ModelFunction(kind="butterworth", omega0_rad_s=w, a1=2.0 / w, a2=2.0 / w**2, a3=1.0 / w**3)
    if kind == "bessel":
        if bessel_norm not in ("phase", "delay", "mag"):
            raise ConfigError(f"unknown Bessel normalization {bessel_norm!r}; use 'phase', 'delay' or 'mag'")
        c1, c2, c3 = _bessel_prototype(bessel_norm)
        return ModelFunction(kind="bessel", omega0_rad_s=w, a1=c1 / w, a2=c2 / w**2, a3=c3 / w**3, norm=bessel_norm)
    raise ConfigError(f"unknown model function {kind!r}; use one of {', '.join(MODEL_KINDS)}")
