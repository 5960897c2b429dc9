"""The TRUE plant of a bundled simulator profile as the companion's design sees a plant: in its thrusters' force
units (α, drag and bias over the full-scale force; sim.physics: α ẍ + drag + δ = full_scale·f), with the thruster
map of its ``[*.thrusters]`` section (dead band in µs of the 400 µs half range, u|u| or linear, reverse ratio, lag)."""

from __future__ import annotations

from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel
from sim.profile import ThrusterProfile, load_profile


def true_plant(profile: str, axis: str) -> tuple[PlantModel, ThrusterMap]:
    """(plant in force units, thruster map) of ``axis`` (``yaw`` or ``heave``) of the simulator profile."""
    p = load_profile(profile)
    th: ThrusterProfile
    if axis == "yaw":
        y = p.yaw
        alpha, k_lin, k_quad, bias, full, th = (y.alpha, y.k_r_N_m_s_per_rad, y.k_rr_N_m_s2_per_rad2, y.bias_N_m,
                                                y.full_scale_N_m, y.thrusters)  # fmt: skip
    else:
        h = p.heave
        alpha, k_lin, k_quad, bias, full, th = (h.alpha, h.k_w_N_s_per_m, h.k_ww_N_s2_per_m2, h.bias_N,
                                                h.full_scale_N, h.thrusters)  # fmt: skip
    actuator = ThrusterMap(dead_band=th.dead_band_us / 400.0, exponent=2.0 if th.curve == "quadratic" else 1.0,
                           reverse_ratio=th.reverse_ratio, lag_s=th.time_constant_s, source="profile")  # fmt: skip
    return PlantModel(alpha / full, k_lin / full, k_quad / full, bias / full), actuator
