"""The least-squares problem of the output-error refinement (:mod:`selfosc_mav.ident.refine`).

Residuals are measured − simulated position at every fitted sample of every record (the forward model of
:mod:`selfosc_mav.ident.forward_model`); the Jacobian is by finite differences; confidence intervals come
from it at the optimum (cov = s²·(JᵀJ)⁻¹ with s² the residual variance).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from selfosc_mav.enums import Structure
from selfosc_mav.errors import IdentificationError
from selfosc_mav.ident.forward_model import hermite, simulate_nodes
from selfosc_mav.ident.refined_fit import PARAMETER_NAMES, FitStd, RefinedFit
from selfosc_mav.ident.segment import PreparedSegment

__all__ = ["fit_output_error"]

FloatArray = NDArray[np.float64]


def fit_output_error(
    prepared: list[PreparedSegment], structure: Structure, start: dict[str, float], fit_delay: bool, tau_max: float,
    period: float, h_max: float, max_evaluations: int, max_restarts: int = 3, fit_lag: bool = False,
) -> RefinedFit:  # fmt: skip
    """The least-squares problem itself (Levenberg–Marquardt, unbounded internal coordinates).

    α (and the single drag of a linear/nonlinear structure) are fitted as logarithms, so they stay > 0
    without bounds; δ, τ and the affine drags are free. No bounds matters: a true τ of 0 (or a true k_x of 0
    in an affine fit) lies inside the search space, so the optimizer converges to it and the Jacobian
    covariance is the usual one; a slightly negative estimate is a statistical result, reported as is.
    The actuator lag T_a (``fit_lag``) is free too; the model uses max(T_a, 0).
    """
    names: list[str] = ["alpha"]
    log_params = {"alpha"}
    theta0: list[float] = [math.log(start["alpha"])]
    scale: list[float] = [1.0]
    amp = max(float(np.max([np.ptp(p.y) for p in prepared])), 1e-9)
    vel = amp / max(period, 1e-6)
    u_amp = max(float(np.max(np.abs(p.change_u))) if p.change_u.size else 1.0 for p in prepared)
    if structure == Structure.LINEAR:
        names.append("k_lin")
        log_params.add("k_lin")
        theta0.append(math.log(start["k_lin"]))
        scale.append(1.0)
    elif structure == Structure.NONLINEAR:
        names.append("k_quad")
        log_params.add("k_quad")
        theta0.append(math.log(start["k_quad"]))
        scale.append(1.0)
    else:
        drag_scale = max(start["k_lin"], start["k_quad"] * vel, 1e-9)
        names += ["k_lin", "k_quad"]
        theta0 += [start["k_lin"], start["k_quad"]]
        scale += [drag_scale, drag_scale / max(vel, 1e-9)]
    names.append("delta")
    theta0.append(start["delta"])
    scale.append(max(abs(start["delta"]), 1e-3 * u_amp))
    if fit_delay:
        names.append("delay_s")
        theta0.append(min(start["delay_s"], tau_max))
        scale.append(max(0.01 * period, abs(start["delay_s"])))
    if fit_lag:
        names.append("lag_s")
        theta0.append(max(start.get("lag_s", 0.0), 0.0))
        scale.append(max(0.01 * period, abs(start.get("lag_s", 0.0))))
    n_plant = len(names)
    for i, p in enumerate(prepared):
        names += [f"x0[{i}]", f"v0[{i}]"]
        theta0 += [p.x0, p.v0]
        scale += [amp, max(vel, abs(p.v0))]
    # a slowly varying bias (PreparedSegment.bias_knots, ident.bias): its coefficients come after all initial
    # states, so those keep their places; each record's own columns are bias_cols[i]. Each record's knots have
    # zero mean over it (BiasKnots), so a joint fit's shared δ would force one mean bias on records taken at
    # different times: under a current that varied, each knotted record after the first gets its own mean offset
    # from δ (its last column, bias_offset[i]; δ stays the first knotted record's mean).
    bias_cols: list[list[int]] = []
    offset_cols: list[int | None] = []
    first_knotted = next((i for i, p in enumerate(prepared) if p.bias_knots is not None), None)
    for i, p in enumerate(prepared):
        k = p.bias_knots.count if p.bias_knots is not None else 0
        bias_cols.append(list(range(len(names), len(names) + k)))
        names += [f"bias[{i}][{j}]" for j in range(1, k + 1)]
        theta0 += list(p.bias_knots.start) if p.bias_knots is not None and p.bias_knots.start else [0.0] * k
        scale += [max(abs(start["delta"]), 0.1 * u_amp)] * k
        if p.bias_knots is not None and i != first_knotted:
            offset_cols.append(len(names))
            bias_cols[i].append(len(names))
            names.append(f"bias_offset[{i}]")
            theta0.append(0.0)
            scale.append(max(abs(start["delta"]), 0.1 * u_amp))
        else:
            offset_cols.append(None)
    index = {n: i for i, n in enumerate(names)}
    tau_col = index.get("delay_s", -1)
    n_samples = sum(p.t.size for p in prepared)
    offsets = np.cumsum([0] + [p.t.size for p in prepared])
    evaluations = 0
    diff_rel = 1e-6
    big = 1e3 * amp  # residual for a simulation that blew up (keeps the optimizer away from there)

    def physical(theta: FloatArray, name: str, default: float = 0.0) -> float:
        if name not in index:
            return default
        v = float(theta[index[name]])
        return math.exp(min(v, 700.0)) if name in log_params else v

    def unpack(theta: FloatArray) -> tuple[float, float, float, float, float, float]:
        return (physical(theta, "alpha"), physical(theta, "k_lin"), physical(theta, "k_quad"), physical(theta, "delta"),
                physical(theta, "delay_s", start["delay_s"]), physical(theta, "lag_s"))  # fmt: skip

    def simulate(i: int, theta: FloatArray) -> FloatArray:
        p = prepared[i]
        a, kl, kq, d, tau, lag = unpack(theta)
        x0 = float(theta[n_plant + 2 * i])
        v0 = float(theta[n_plant + 2 * i + 1])
        knots = p.bias_knots
        own = offset_cols[i]
        coefficients = [float(theta[c]) for c in bias_cols[i] if c != own]
        bias = knots.function(coefficients) if knots is not None else None
        if own is not None:
            d += float(theta[own])
        with np.errstate(all="ignore"):
            try:
                nt, nx, nv = simulate_nodes(p, a, kl, kq, d, tau, x0, v0, h_max, max(lag, 0.0), bias)
            except (OverflowError, ZeroDivisionError):
                return np.full(p.t.size, big)
            out = hermite(nt, nx, nv, p.t) - p.y
        return np.where(np.isfinite(out), out, big)

    # The residuals at the last point asked for, by record. Levenberg–Marquardt (MINPACK lmder) asks for the
    # Jacobian only at the point whose residuals it just accepted, so its base simulation is this one: reused, it
    # is one simulation of the 7–10 a Jacobian column set costs per record fewer (the same numbers: same θ, same
    # arithmetic). The evaluations are counted as before (RefinedFit.evaluations is the fit's cost as asked).
    last: list[tuple[FloatArray, list[FloatArray]]] = []

    def residuals(theta: FloatArray) -> FloatArray:
        nonlocal evaluations
        evaluations += len(prepared)
        outs = [simulate(i, theta) for i in range(len(prepared))]
        last[:] = [(theta.copy(), outs)]
        return np.concatenate(outs)

    def base_of(i: int, theta: FloatArray) -> FloatArray:
        if last and np.array_equal(last[0][0], theta):
            return last[0][1][i]
        return simulate(i, theta)

    def jacobian(theta: FloatArray) -> FloatArray:
        """Forward differences, one plain-float simulation per column (the fast path)."""
        nonlocal evaluations
        jac = np.zeros((n_samples, theta.size))
        for i in range(len(prepared)):
            rows = slice(int(offsets[i]), int(offsets[i + 1]))
            base = base_of(i, theta)
            evaluations += 1
            for col in [*range(n_plant), n_plant + 2 * i, n_plant + 2 * i + 1, *bias_cols[i]]:
                if col == tau_col:
                    # Central differences on a coarse step: moving the delayed breakpoints moves the whole
                    # integration grid, whose (tiny) interpolation error would swamp a fine forward step.
                    step = 1e-3 * period
                    up = theta.copy()
                    up[col] += step
                    down = theta.copy()
                    down[col] -= step
                    jac[rows, col] = (simulate(i, up) - simulate(i, down)) / (2.0 * step)
                    evaluations += 2
                    continue
                step = diff_rel * max(abs(float(theta[col])), scale[col])
                moved = theta.copy()
                moved[col] += step
                jac[rows, col] = (simulate(i, moved) - base) / step
                evaluations += 1
        return jac

    x0_vec = np.asarray(theta0, dtype=float)
    # The plant parameters and τ lie in a long, curved valley (a slower plant with less delay looks much
    # the same); Levenberg–Marquardt's damping can grow until it creeps along it. Restarting from where it
    # stopped resets the damping, so restart until a restart no longer lowers the cost measurably.
    cost = math.inf
    result = None
    for _restart in range(max_restarts):
        try:
            attempt = least_squares(
                residuals, x0_vec, jac=jacobian, method="lm", x_scale="jac",
                max_nfev=max_evaluations, xtol=1e-10, ftol=1e-10, gtol=1e-10,
            )  # fmt: skip
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise IdentificationError(f"output-error refinement failed: {exc}") from exc
        improved = attempt.cost < cost * (1.0 - 1e-7)
        if result is None or attempt.cost < result.cost:
            result = attempt
        if not improved:
            break
        cost = attempt.cost
        x0_vec = attempt.x
    assert result is not None
    theta = result.x
    res = result.fun
    if not np.all(np.isfinite(res)) or np.any(np.abs(res) >= big):
        raise IdentificationError("output-error refinement diverged (the simulated response blew up)")
    dof = max(n_samples - theta.size, 1)
    s2 = float(res @ res) / dof
    jac = jacobian(theta)
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # a blown-up column gives inf std, not a warning
            cov = np.linalg.pinv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        cov = np.full((theta.size, theta.size), np.nan)
    # internal → physical: d(exp θ) = exp θ · dθ (delta method)
    factor = np.array([physical(theta, n) if n in log_params else 1.0 for n in names])
    cov = cov * np.outer(factor, factor)
    stds_vec = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    a, kl, kq, d, tau, lag = unpack(theta)
    std = FitStd(**{name: (float(stds_vec[index[name]]) if name in index else 0.0) for name in PARAMETER_NAMES})
    rms = math.sqrt(float(res @ res) / res.size)
    y_all = np.concatenate([p.y - np.mean(p.y) for p in prepared])
    spread = math.sqrt(float(y_all @ y_all) / y_all.size)
    states = tuple((float(theta[n_plant + 2 * i]), float(theta[n_plant + 2 * i + 1])) for i in range(len(prepared)))
    return RefinedFit(
        structure=structure, alpha=a, k_lin=kl, k_quad=kq, delta=d, delay_s=tau, std=std,
        rms_residual=rms, relative_residual=rms / spread if spread > 0 else math.inf, samples=n_samples,
        initial_states=states, success=bool(result.status > 0), message=str(result.message),
        evaluations=evaluations, fitted_delay=fit_delay, lag_s=max(lag, 0.0), fitted_lag=fit_lag,
        lag_choice="on" if fit_lag else "off", covariance=tuple(tuple(row) for row in cov.tolist()),
    )  # fmt: skip
