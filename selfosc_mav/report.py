"""What a tuning run leaves behind: a JSON report, a human summary, a plot.

The report is SI units and radians, gains in normalized command units (full stick = 1), plus physical
values where the vehicle profile gives a full-scale force or moment.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.files import write_atomic

log = logging.getLogger(__name__)


class ModelParameters(BaseModel):
    """α, k_lin (k_x), k_quad (k_xx), δ of eqs. (1), (2), (15)."""

    model_config = ConfigDict(extra="forbid")

    alpha: float
    k_lin: float
    k_quad: float
    delta: float


class ExperimentSummary(BaseModel):
    model_config = ConfigDict(extra="forbid")

    record: str | None
    hysteresis: float
    relay_amplitude: float
    amplitude: float
    frequency_rad_s: float
    t_high_s: float
    t_low_s: float
    periods_used: int
    steady: bool
    duration_s: float
    telemetry_rate_hz: float | None
    delay_s: float
    """Loop delay folded into ``estimates`` (describing function rotated by ωτ): sampling + transport [s]."""
    estimates: ModelParameters
    """Describing-function estimates (eqs. 3–6) with the delay correction."""
    estimates_std: ModelParameters | None = None
    delay_sampling_s: float | None = None
    """Mean lag of the relay switch behind the threshold crossing (half a sample interval on average) [s]."""
    delay_transport_s: float | None = None
    """Command-to-measurement transport delay: fitted by the refinement, or given by the user [s]."""
    delay_transport_std_s: float | None = None
    delay_source: Literal["fitted", "given", "none", "echo"] | None = None
    """Where ``delay_transport_s`` came from: the refinement's fit, the user, the override echo (no fit), none."""
    delay_echo: dict[str, float | int] | None = None
    """Command-path delay from the override echo in RC_CHANNELS (sample stamp → command applied, vehicle time):
    ``delay_s`` ± ``std_s``, bracketed on average by ``lower_s``..``upper_s``, from ``switches`` switches. A lower
    bound of the whole loop's delay; it does not see measurement latency."""
    estimates_paper: ModelParameters | None = None
    """Describing-function estimates exactly as the paper's eqs. (3)–(6), no delay correction."""
    refined: dict[str, dict[str, Any]] | None = None
    """Output-error fits per structure (linear, nonlinear, affine): values, std, 95 % CI, residual."""
    periods_elapsed: float | None = None
    """Oscillation periods from the first relay switch to the end of the experiment."""
    stop_reason: str | None = None


class VerificationSummary(BaseModel):
    model_config = ConfigDict(extra="forbid")

    step: float
    nise: float
    """Normalized integral-square error: ∫(y − y_m)² dt / ∫(1 − y_m)² dt on the normalized step."""
    passed: bool
    threshold: float
    duration_s: float
    reverted: bool = False
    baseline_nise: float | None = None
    """NISE of the same step on the gains the vehicle had before (measured only when the new gains missed the
    threshold without --revert-on-fail: the better of the two sets is kept)."""
    time_s: list[float] = []
    response: list[float] = []
    model_response: list[float] = []


class TuneReport(BaseModel):
    """The JSON report of ``tune-yaw`` / ``tune-depth`` / ``analyze``."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["selfosc-mav-report/1"] = "selfosc-mav-report/1"
    axis: Literal["yaw", "heave"]
    vehicle: str
    started_utc: str
    experiments: list[ExperimentSummary]
    primary_experiment: int
    model: Literal["linear", "nonlinear", "affine"]
    model_choice: dict[str, Any]
    identified: ModelParameters
    """What the design used: the refined estimates (default) or the describing-function ones (estimator)."""
    identified_physical: ModelParameters | None = None
    estimator: Literal["refined", "df"] = "df"
    identified_df: ModelParameters | None = None
    """Describing-function estimates (delay-corrected) of the chosen structure."""
    identified_refined: ModelParameters | None = None
    """Output-error estimates of the chosen structure (joint fit of both experiments for the affine one)."""
    identified_refined_std: ModelParameters | None = None
    identified_df_physical: ModelParameters | None = None
    identified_refined_physical: ModelParameters | None = None
    full_scale: float | None = None
    design: dict[str, Any]
    design_physical: dict[str, float] | None = None
    dialect: str
    dialect_mapping: dict[str, Any] | None = None
    """ArduSub dialects: the cascade mapping (selfosc_mav.design.ardusub.ArduSubMapping.to_json_dict)."""
    params_written: dict[str, float] = {}
    params_planned: dict[str, float] = {}
    written: bool = False
    verified: bool = False
    readback: dict[str, float] = {}
    backup: str | None = None
    tuned_params_file: str | None = None
    verification: VerificationSummary | None = None
    notes: list[str] = []

    def save(self, path: Path) -> Path:
        return write_atomic(path, self.model_dump_json(indent=2) + "\n")


def _unit(axis: str) -> tuple[str, float]:
    return ("°", 180.0 / math.pi) if axis == "yaw" else ("m", 1.0)


def human_summary(report: TuneReport) -> str:
    """A few lines a person reads at the end of a run."""
    unit, scale = _unit(report.axis)
    lines = [f"{report.axis} tuning of {report.vehicle}"]
    for number, exp in enumerate(report.experiments, start=1):
        mark = " (used for identification)" if number - 1 == report.primary_experiment else ""
        lines.append(
            f"  experiment {number}: x_a {exp.hysteresis * scale:.3g}{unit}, C {exp.relay_amplitude:.3g} → "
            f"X_m {exp.amplitude * scale:.3g}{unit}, ω {exp.frequency_rad_s:.4g} rad/s, "
            f"{exp.periods_used} periods in {exp.duration_s:.1f} s{mark}"
        )
    ident = report.identified
    lines.append(
        f"  model: {report.model}; α {ident.alpha:.4g}, k_lin {ident.k_lin:.4g}, k_quad {ident.k_quad:.4g}, "
        f"δ {ident.delta:.4g} (command units)"
    )
    if report.identified_physical is not None:
        p = report.identified_physical
        lines.append(f"  physical: α {p.alpha:.4g}, k_lin {p.k_lin:.4g}, k_quad {p.k_quad:.4g}, δ {p.delta:.4g}")
    other = report.identified_df if report.estimator == "refined" else report.identified_refined
    if other is not None:
        label = "describing function" if report.estimator == "refined" else "refined (not used)"
        lines.append(f"  design uses the {report.estimator} estimates; {label}: α {other.alpha:.4g}, "
                     f"k_lin {other.k_lin:.4g}, k_quad {other.k_quad:.4g}, δ {other.delta:.4g}")
    for number, exp in enumerate(report.experiments, start=1):
        if exp.delay_transport_s is not None:
            lines.append(
                f"  experiment {number} loop delay: sampling {1e3 * (exp.delay_sampling_s or 0.0):.1f} ms + "
                f"transport {1e3 * exp.delay_transport_s:.1f} ms ({exp.delay_source}); "
                f"{exp.periods_elapsed or 0.0:.1f} periods, stopped by {exp.stop_reason or 'analysis'}"
            )
        if exp.delay_echo is not None:
            e = exp.delay_echo
            lines.append(
                f"  experiment {number} command path (override echo, {e['switches']} switches): "
                f"{1e3 * e['delay_s']:.1f} ms (between {1e3 * e['lower_s']:.1f} and {1e3 * e['upper_s']:.1f} ms)"
            )
    d = report.design
    stab = d.get("stability", {})
    verdict = "stable" if stab.get("stable") else "NOT stable"
    limit = d.get("rate_limit")
    limit_text = f", |ẋ| limit {limit:.4g}" if limit is not None else ""
    lines.append(
        f"  I-PD: KI {d['KI']:.4g}, KP {d['KP']:.4g}, KD {d['KD']:.4g}, k_nl {d['k_nl']:.4g}{limit_text}; "
        f"condition ({stab.get('condition')}): {stab.get('statement', '')} → {verdict}"
    )
    if report.dialect_mapping is not None:
        m = report.dialect_mapping
        poles = ", ".join(f"{re:.3g}{im:+.3g}j" if im else f"{re:.3g}" for re, im in m.get("poles", []))
        lines.append(
            f"  ArduSub {m.get('era')} cascade ({'exact' if m.get('exact') else 'nearest feasible'}): poles {poles}; "
            f"predicted NISE {m.get('nise_predicted', float('nan')):.3%} (ArduSub defaults "
            f"{m.get('nise_defaults', float('nan')):.3%})"
        )
    if report.written:
        lines.append(f"  wrote {len(report.params_written)} parameters ({report.dialect}), read back equal")
    elif report.params_planned:
        lines.append(f"  not written ({report.dialect}): " + ", ".join(f"{k}={v:.6g}" for k, v in
                                                                       report.params_planned.items()))
    if report.backup:
        lines.append(f"  backup: {report.backup}  (undo: selfosc-mav restore {report.backup})")
    if report.verification is not None:
        v = report.verification
        lines.append(
            f"  verification step {v.step * scale:.3g}{unit}: NISE {v.nise:.3%} "
            f"({'pass' if v.passed else 'FAIL'}, limit {v.threshold:.0%}){' — reverted' if v.reverted else ''}"
        )
        if v.baseline_nise is not None:
            lines.append(f"  previous gains on the same step: NISE {v.baseline_nise:.3%} "
                         f"({'kept, they did better' if v.reverted else 'the new gains do better and are kept'})")
    lines.extend(f"  note: {n}" for n in report.notes)
    return "\n".join(lines)


def plot_report(report: TuneReport, records: list[RunRecord], path: Path) -> Path | None:
    """PNG of the oscillations (and the verification step). None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.info("matplotlib not installed: no plot")
        return None
    unit, scale = _unit(report.axis)
    rows = len(records) + (1 if report.verification is not None else 0)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 3.0 * rows), squeeze=False)
    for number, (record, ax) in enumerate(zip(records, axes[:, 0], strict=False), start=1):
        i0 = record.relay_start_index
        t = [x - record.time_s[i0] for x in record.time_s[i0:]] if record.relay_samples else []
        e = [x * scale for x in record.error[i0:]]
        ax.plot(t, e, label=f"error e [{unit}]")
        ax.axhline(record.hysteresis * scale, color="grey", lw=0.8, ls="--")
        ax.axhline(-record.hysteresis * scale, color="grey", lw=0.8, ls="--", label="±x_a")
        ax2 = ax.twinx()
        ax2.step(t, record.command[i0:], where="post", color="tab:red", alpha=0.5, label="relay output u")
        ax2.set_ylabel("u [command]")
        ax.set_title(f"{report.axis} experiment {number}: x_a {record.hysteresis * scale:.3g}{unit}, "
                     f"C {record.relay_amplitude:.3g} ({record.outcome})")
        ax.set_xlabel("vehicle time since relay start [s]")
        ax.legend(loc="upper left")
        ax2.legend(loc="upper right")
    if report.verification is not None:
        v = report.verification
        ax = axes[-1, 0]
        ax.plot(v.time_s, v.response, label="measured (normalized)")
        ax.plot(v.time_s, v.model_response, "--", label="model function")
        ax.set_title(f"verification step {v.step * scale:.3g}{unit}: NISE {v.nise:.2%}")
        ax.set_xlabel("vehicle time since step [s]")
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
