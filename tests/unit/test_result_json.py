"""The JSON form of every ident/design result type, pinned against a golden file.

The golden file (tests/unit/golden/result_json.json) was written from the hand-written ``to_json_dict``
methods before the result types became pydantic models; their ``model_dump(mode="json")`` must give the same
keys, nesting and values, so the report keeps its shape (the order of keys may differ: pydantic puts computed
fields last). Regenerate only on purpose:
``UPDATE_GOLDEN=1 pytest tests/unit/test_result_json.py``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from selfosc_mav.design.ardusub import map_design
from selfosc_mav.design.ipd import ErrorBounds, design_ipd
from selfosc_mav.design.model_function import model_function
from selfosc_mav.ident.echo_delay import echo_delay
from selfosc_mav.ident.estimators import Estimates
from selfosc_mav.ident.input_gain import input_gain
from selfosc_mav.ident.model_select import choose_model, solve_affine
from selfosc_mav.ident.refine import RecordSegment, RefinedFit, refine, simulate_response

GOLDEN = Path(__file__).parent / "golden" / "result_json.json"


def dump(obj: Any) -> Any:
    """The object's JSON form."""
    return obj.model_dump(mode="json")


def _estimates(alpha: float, k_lin: float, k_quad: float, amplitude: float, omega: float) -> Estimates:
    return Estimates(
        alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=0.01, alpha_std=0.001, k_lin_std=0.002, k_quad_std=0.003,
        delta_std=0.0005, amplitude=amplitude, omega_rad_s=omega, hysteresis=0.1, relay_amplitude=0.3,
        delay_s=0.05, cycles_used=4,
    )  # fmt: skip


def _record() -> RecordSegment:
    """A deterministic relay-like record whose response is the forward model's own (plus a fixed ripple)."""
    t = np.arange(0.0, 12.0, 0.1)
    command = np.where(np.sin(2.0 * np.pi * t / 2.0) >= 0.0, 0.2, -0.2)
    seed = RecordSegment(t, np.zeros_like(t), command, fit_start=5)
    y = simulate_response(seed, alpha=0.13, k_lin=0.5, k_quad=0.02, delta=0.0, delay_s=0.1, x0=0.0, v0=0.0)
    y = y + 1e-4 * np.sin(7.0 * t[5:])
    return RecordSegment(t, np.concatenate([np.zeros(5), y]), command, fit_start=5)


def build() -> dict[str, Any]:
    """Representative objects of each result type, by name."""
    bessel = model_function("bessel", 1.5)
    butter = model_function("butterworth", 2.0)
    designs = {
        "ipd_linear_negative_kd": design_ipd(78.97 / 300.0, 298.48 / 300.0, None, None, "linear", bessel),
        "ipd_linear_clamped": design_ipd(0.26, 0.99, None, 0.02, "linear", bessel, negative_kd="clamp"),
        "ipd_nonlinear": design_ipd(0.98, None, 1.305, None, "nonlinear", bessel),
        "ipd_affine_linear": design_ipd(0.3, 0.2, 0.4, -0.01, "affine", butter, controller="linear"),
        "ipd_affine_nonlinear": design_ipd(0.3, 0.2, 0.4, 0.0, "affine", butter, controller="nonlinear"),
        "ipd_affine_affine": design_ipd(0.3, 0.2, 0.4, 0.03, "affine", butter),
        "ipd_unstable": design_ipd(0.3, 5.0, None, None, "linear", butter, ErrorBounds(p_k=0.5, p_alpha=0.8)),
    }
    objects: dict[str, Any] = dict(designs)
    objects.update({f"stability_{name[4:]}": d.stability for name, d in designs.items()})
    linear = design_ipd(0.1034, 0.155, 0.0, 0.0, "linear", model_function("bessel", 1.0))
    mappings = {
        "ardusub_yaw_exact": map_design("yaw", linear),
        "ardusub_yaw_nearest": map_design("yaw", designs["ipd_linear_negative_kd"]),
        "ardusub_yaw_nonlinear": map_design(
            "yaw", design_ipd(0.1034, 0.155, 0.1317, -0.3, "nonlinear", model_function("bessel", 1.0))
        ),
        "ardusub_heave_46": map_design(
            "heave", design_ipd(0.201, 0.206, 0.0, -0.014, "linear", model_function("bessel", 0.8)), "4.6"
        ),
        "ardusub_heave_47": map_design(
            "heave", design_ipd(0.201, 0.206, 0.0, -0.014, "linear", model_function("bessel", 0.8)), "4.7"
        ),
    }
    objects.update(mappings)
    objects["equivalent_target"] = mappings["ardusub_yaw_exact"].target
    objects["equivalent_achieved"] = mappings["ardusub_heave_47"].achieved
    switches = [(1.0 + 0.5 * k, 1500 + (100 if k % 2 else -100)) for k in range(8)]
    echo_t = [1.0 + 0.05 * k for k in range(90)]
    echo_pwm = [next((p for t, p in reversed(switches) if t + 0.12 <= et), 1500) for et in echo_t]
    objects["echo_delay"] = echo_delay(switches, echo_t, echo_pwm)
    primary = _estimates(0.13, 0.52, 0.9, 0.15, 3.1)
    secondary = _estimates(0.135, 0.61, 0.8, 0.3, 2.4)
    objects["affine_model"] = solve_affine(primary, secondary)
    objects["model_choice"] = choose_model(primary, secondary)
    objects["model_choice_no_affine"] = choose_model(primary, primary)
    objects["input_gain_linear"] = input_gain([0.2, 0.4], [0.13, 0.131])
    objects["input_gain_quadratic"] = input_gain([0.25, 0.4, 0.3], [0.2, 0.125, 0.17])
    record = _record()
    common = dict(alpha=0.15, k_lin=0.45, k_quad=0.03, delta=0.0, delay_s=0.05)
    objects["refined_affine_auto"] = refine(record, structure="affine", **common)
    objects["refined_linear_lag_on"] = refine(record, structure="linear", lag="on", lag_s=0.02, **common)
    objects["refined_nonlinear_fixed_delay"] = refine(record, structure="nonlinear", fit_delay=False, **common)
    objects["refined_built"] = RefinedFit(
        structure="linear", alpha=0.2, k_lin=0.4, k_quad=0.0, delta=0.01, delay_s=0.12,
        std={"alpha": 0.01, "k_lin": 0.02, "k_quad": 0.0, "delta": 0.001, "delay_s": 0.005, "lag_s": 0.0},
        rms_residual=0.003, relative_residual=math.inf, samples=100, initial_states=((0.1, 0.0),), success=True,
        message="ok", evaluations=42, fitted_delay=True, lag_s=0.0, fitted_lag=False, lag_choice="auto: delay",
    )  # fmt: skip
    return objects


# Floats agree to CLOSE_REL / CLOSE_ABS (the gain mapping is an iterative fit too: 1e-8 relative between hosts),
# except the output-error fits' (FIT_REL / FIT_ABS): on a 12 s synthetic record the
# optimum is flat along α against the lag and delay, so where least_squares stops follows the CPU's BLAS kernels;
# on an AMD EPYC host the lag came out 0.25 % and α 1.3e-5 off the golden made on another machine. This test pins
# the JSON's shape and values; the fits' accuracy is tested against known plants elsewhere (tests/unit/test_refine*).
CLOSE_REL, CLOSE_ABS = 1e-6, 1e-9
FIT_REL, FIT_ABS = 1e-2, 1e-6
FITTED = ("refined_affine_auto", "refined_linear_lag_on", "refined_nonlinear_fixed_delay")


def _same(actual: Any, expected: Any, path: str) -> None:
    """Same JSON shape (keys, types) and values (floats within the tolerances above)."""
    if isinstance(expected, dict):
        assert isinstance(actual, dict), path
        assert sorted(actual) == sorted(expected), path  # a computed field comes after the stored ones
        for key in expected:
            _same(actual[key], expected[key], f"{path}.{key}")
    elif isinstance(expected, list):
        assert isinstance(actual, list), path
        assert len(actual) == len(expected), path
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            _same(a, e, f"{path}[{i}]")
    elif isinstance(expected, float):
        assert type(actual) is float, (path, actual)
        fitted = path.startswith(FITTED)
        rel, abs_ = (FIT_REL, FIT_ABS) if fitted else (CLOSE_REL, CLOSE_ABS)
        assert actual == pytest.approx(expected, rel=rel, abs=abs_, nan_ok=True), path
    else:
        assert type(actual) is type(expected), (path, actual, expected)
        assert actual == expected, path


def _plain(value: Any) -> Any:
    """The dump as json.load gives it back (tuples → lists, numpy floats → float), to compare like with like."""
    return json.loads(json.dumps(value, allow_nan=True))


def test_result_json_matches_golden() -> None:
    dumps = {name: dump(obj) for name, obj in build().items()}
    if os.environ.get("UPDATE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(dumps, indent=1, allow_nan=True) + "\n", encoding="utf-8")
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    assert list(dumps) == list(golden)
    for name, value in dumps.items():
        assert _plain(value) == value or _has_nan(value), f"{name}: not plain JSON data"
        _same(value, golden[name], name)


def _has_nan(value: Any) -> bool:
    text = json.dumps(value, allow_nan=True)
    return "NaN" in text
