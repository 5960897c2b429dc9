"""Design from a given model and thruster map, write the gains to a running simulator and make the verification
step, with the project's own code: :func:`selfosc_mav.design.ipd.design_ipd`, the ``ipd`` dialect, the
:class:`~selfosc_mav.transaction.GainTransaction` (backup → write → read back → ``--verify`` step) over a
:class:`~selfosc_mav.link.mavlink.MavlinkLink`. No relay experiment: the model is given (e.g. the simulator's
truth), so what is measured is the design and the compensation alone (issue 13).

Used by ``benchmarks/ipd_compensation.py`` and the slow integration test of the compensation.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from selfosc_mav.axes import Axis, spec
from selfosc_mav.config import load_profile
from selfosc_mav.design.dialects import ipd_parameters
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import model_function
from selfosc_mav.enums import Structure
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.results import Verification
from selfosc_mav.transaction import GainTransaction, StepPlan, drop_absent_compensation, verification_window_s
from selfosc_mav.verify import step_guard


@dataclass(frozen=True)
class TrueModel:
    """A plant α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = τ in physical units [kg·m², N·m·s/rad ... or kg, N·s/m ...], its
    full-scale force or moment and its thruster map (the simulator profile's truth)."""

    alpha: float
    k_lin: float
    k_quad: float
    delta: float
    full_scale: float
    structure: Structure
    actuator: ThrusterMap

    def design(self, omega0_rad_s: float, *, compensate: bool = True, kind: str = "bessel") -> IPDDesign:
        """The I-PD design in the map's normalized force units (plant / full scale)."""
        fs = self.full_scale
        return design_ipd(
            self.alpha / fs,
            self.k_lin / fs,
            self.k_quad / fs,
            self.delta / fs,
            self.structure,
            model_function(kind, omega0_rad_s),
            actuator=self.actuator if compensate else None,
        )


_T200 = ThrusterMap(dead_band=25.0 / 400.0, exponent=2.0, reverse_ratio=0.8, lag_s=0.1, source="profile")
#: params/sim/bluerov2_heavy.toml: yaw I 0.37 + added 0.2215 kg·m², N_r|r| 1.50, 28 N·m; heave m 13.5 + added
#: 18.69 kg, Z_w 33, Z_w|w| 190, weight − buoyancy −2.3 N, 160 N; T200 thrusters (25 µs, u|u|, reverse 0.8, 0.1 s).
BLUEROV2_HEAVY: dict[Axis, TrueModel] = {
    Axis.YAW: TrueModel(0.37 + 0.2215, 0.0, 1.50, 0.0, 28.0, Structure.NONLINEAR, _T200),
    Axis.HEAVE: TrueModel(13.5 + 18.69, 33.0, 190.0, -2.3, 160.0, Structure.AFFINE, _T200),
}


def write_and_verify(
    address: str,
    axis: Axis,
    design: IPDDesign,
    *,
    vehicle_profile: str = "bluerov2_heavy",
    step: float | None = None,
    duration_s: float | None = None,
    threshold: float = 0.05,
    out_dir: Path | None = None,
) -> tuple[Verification, list[str]]:
    """Write ``design`` in the ``ipd`` dialect to the simulator at ``address`` (a ``host:port`` it listens on),
    arm, and make the verification step; returns the verification and the transaction's notes.

    ``step`` [rad or m, SI] and ``duration_s`` default to the tune pipeline's (the axis's default step, the
    window of :func:`~selfosc_mav.transaction.verification_window_s`). ``revert_on_fail``: a miss restores the
    simulator's previous gains (so it stays a measurement of the new ones only).
    """
    profile = load_profile(vehicle_profile)
    mf = design.model
    with MavlinkLink.connect(f"udpout:{address}", timeout_s=10.0) as link, tempfile.TemporaryDirectory() as tmp:
        planned, absent = drop_absent_compensation(link, axis, ipd_parameters(axis, design))
        transaction = GainTransaction(link, planned)
        transaction.back_up(out_dir or Path(tmp), profile.name, axis, "ipd")
        transaction.write_and_read_back()
        if not link.status().armed:
            link.arm()
        # the rate the relay experiments would have left the measurement at (the profile's): at the default few
        # Hz the step's first sample, its time origin, comes up to a sample interval late
        link.request_rate(spec(axis).measurement_message, profile.link.telemetry_rate_hz)
        transaction.verify(StepPlan(
            axis=axis, model_function=mf, step=step or spec(axis).default_verify_step_si,
            duration_s=duration_s or verification_window_s(mf.omega0_rad_s), nise_threshold=threshold,
            guard=step_guard(profile, axis), revert_on_fail=True, explicit_duration=duration_s is not None,
        ))  # fmt: skip
        assert transaction.verification is not None
        return transaction.verification, ([absent] if absent else []) + transaction.notes
