"""Views of a tune's result (:class:`selfosc_mav.results.TuneResult`): the JSON report file, a human summary,
a plot.

The report is SI units and radians, gains in normalized command units (full stick = 1), plus physical
values where the vehicle profile gives a full-scale force or moment.
"""

from __future__ import annotations

import logging
from pathlib import Path

from selfosc_mav.axes import Axis, spec
from selfosc_mav.enums import Estimator
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.files import write_atomic
from selfosc_mav.results import TuneResult

log = logging.getLogger(__name__)


def save_report(report: TuneResult, path: Path) -> Path:
    """The JSON report (``report.model_dump``), written atomically."""
    return write_atomic(path, report.model_dump_json(indent=2) + "\n")


def _unit(axis: Axis) -> tuple[str, float]:
    s = spec(axis)
    return s.display_unit, s.display_per_si


def human_summary(report: TuneResult) -> str:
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
        f"δ {ident.delta:.4g} ({'force' if report.actuator is not None and not report.actuator.linear else 'command'} "
        "units)"
    )
    if report.actuator is not None and not report.actuator.linear:
        a = report.actuator
        lines.append(f"  thrusters ({a.source}): f = sign(u)·|u|^{a.exponent:.3g} past a dead band {a.dead_band:.3g}, "
                     f"reverse {a.reverse_ratio:.3g} of forward, lag {a.lag_s:.3g} s; the model is in force units "
                     "(full forward command = 1)")
    if report.identified_physical is not None:
        p = report.identified_physical
        lines.append(f"  physical: α {p.alpha:.4g}, k_lin {p.k_lin:.4g}, k_quad {p.k_quad:.4g}, δ {p.delta:.4g}")
    other = report.identified_df if report.estimator is Estimator.REFINED else report.identified_refined
    if other is not None:
        label = "describing function" if report.estimator is Estimator.REFINED else "refined (not used)"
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
                f"  experiment {number} command path (override echo, {e.switches} switches): "
                f"{1e3 * e.delay_s:.1f} ms (between {1e3 * e.lower_s:.1f} and {1e3 * e.upper_s:.1f} ms)"
            )
    d = report.design
    stab = d.stability
    choice = d.omega0_choice
    why = "as given (profile or --omega0)" if choice is None else f"chosen ({choice.limited_by}): {choice.reason}"
    lines.append(f"  model function: {d.model.kind} ω0 {d.model.omega0_rad_s:.4g} rad/s, {why}")
    limit_text = f", |ẋ| limit {d.rate_limit:.4g}" if d.rate_limit is not None else ""
    lines.append(
        f"  I-PD: KI {d.KI:.4g}, KP {d.KP:.4g}, KD {d.KD:.4g}, k_nl {d.k_nl:.4g}{limit_text}; "
        f"condition ({stab.condition}): {stab.statement} → {'stable' if stab.stable else 'NOT stable'}"
    )
    if report.dialect_mapping is not None:
        m = report.dialect_mapping
        poles = ", ".join(f"{p.real:.3g}{p.imag:+.3g}j" if p.imag else f"{p.real:.3g}" for p in m.poles)
        lines.append(
            f"  ArduSub {m.era} cascade ({'exact' if m.exact else 'nearest feasible'}): poles {poles}; "
            f"predicted NISE {m.nise_predicted:.3%} (ArduSub defaults {m.nise_defaults:.3%})"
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


def plot_report(report: TuneResult, records: list[RunRecord], path: Path) -> Path | None:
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
