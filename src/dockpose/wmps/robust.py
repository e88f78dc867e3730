"""Gross-error rejection and the chi-square gate: one loop for every wMPS estimate.

Whatever is estimated (a body pose from simultaneous constraints, a pose and
twist from a motion window, a single receiver's point), the estimate is
accepted only when its residuals pass a chi-square test against the noise
model; otherwise the constraints that the model cannot explain are removed and
the estimate is made again without them:

1. **Initial inliers.**  From a starting value (the tracked prediction), the
   normalised residuals ``z = r / sigma`` are formed; rows beyond
   ``max(z_limit, 5 s)`` (``s`` their robust scale, ``1.4826 median |z|``,
   which absorbs the prediction's own error) are left out of the first solve.
   Without a starting value every row enters.
2. **Solve** on the inliers.
3. **Gate.**  ``chi2 = sum z^2`` over the inliers (``sigma`` from the noise
   model, times the variance factor in use) against the ``1 - alpha``
   quantile of the chi-square law with ``n - p`` degrees of freedom.  Pass:
   the estimate is reported with the model's covariance.
4. **Reject and re-solve.**  Otherwise every row (also one rejected before)
   beyond ``max(z_limit, 3 s)`` is out, with ``z_limit`` the two-sided normal
   quantile of ``row_alpha / n`` (a family-wise false-rejection probability
   of ``row_alpha`` per estimate) and ``s`` the robust scale of the used rows
   (an estimate pulled by gross errors spreads them over every row: the
   farthest go first); if none is beyond, the worst one.  Back to 2, warm from the last
   estimate, at most ``max_rounds`` times.  An estimate that passes after a
   rejection must have rejected a minority (``max_rejected_share``) of
   *gross* errors: every rejected row beyond ``gross_factor`` times the limit.
   Rejection removes outliers; it never picks a consistent-looking subset out
   of data the model cannot explain.  Rows left out that the accepted
   estimate explains (``|z| <= z_limit``) are taken back and the estimate is
   made again with them.  A pose that never passes is
   reported as :attr:`~dockpose.status.Status.INCONSISTENT` (with rejection
   off: :attr:`~dockpose.status.Status.BAD_FIT`), with empty pose fields.

The estimators plug in through :class:`NodeProblem`: ``solve(use, start)``,
``residuals_mm(estimate)`` and ``sigma_mm(estimate)`` over all rows.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Protocol

import numpy as np
from scipy.stats import chi2, norm

from dockpose.status import Status

#: Robust scale of a normal sample from its median absolute value.
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class GateSettings:
    """The gate and the rejection loop.

    Attributes
    ----------
    alpha : float
        False-alarm probability of the chi-square test per estimate.
    reject : bool
        Reject gross errors and re-solve (False: only test).
    row_alpha : float
        Family-wise probability, per estimate, of rejecting a row of
        consistent data.
    max_rounds : int
        Re-solves allowed after the first solve.
    max_rejected_share : float
        An estimate that passes after rejecting more than this share of its
        constraints is refused.
    max_model_bias_sd : float
        A problem that predicts its rows' systematic error (``model_bias``:
        the lag or interpolation remainder of the static sync modes) is
        refused as :attr:`~dockpose.status.Status.DYNAMIC_ERROR` when that
        error would shift the estimate by more than this many standard
        deviations (Mahalanobis, ``m``) of the noise model as given (with a
        variance factor applied, the shift is not refused); otherwise a shift
        beyond one sd is added to the covariance as ``(1 - 1 / m^2) delta
        delta^T``, so the reported sds cover it (the ``1 / m^2`` part is about
        what the noise of the predicted error alone gives).
    gross_factor : float
        Every constraint rejected from a passing estimate must lie beyond
        this multiple of the rejection limit at that estimate: gross errors
        (a reflection is metres off, a 5 mrad bias hundreds of sigma) stand
        far out, whereas a model misfit leaves many rows just beyond the
        limit, and cutting them off would leave a consistent-looking but
        wrong subset.
    """

    alpha: float = 1e-3
    reject: bool = True
    row_alpha: float = 0.01
    max_rounds: int = 6
    max_rejected_share: float = 0.5
    gross_factor: float = 3.0
    max_model_bias_sd: float = 2.0


def median_of(x: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array (NaN if any value is), without its
    per-call overhead (the gate takes several medians per node)."""
    n = len(x)
    h = n // 2
    if n % 2:
        p = np.partition(x, (h, n - 1))
        m = float(p[h])
    else:
        p = np.partition(x, (h - 1, h, n - 1))
        m = 0.5 * (float(p[h - 1]) + float(p[h]))
    return float("nan") if np.isnan(p[n - 1]) else m


@lru_cache(maxsize=4096)
def chi2_limit(dof: int, alpha: float) -> float:
    """The ``1 - alpha`` quantile of the chi-square law with ``dof`` degrees of freedom."""
    return float(chi2.isf(alpha, dof))


@lru_cache(maxsize=4096)
def z_limit(n_rows: int, row_alpha: float) -> float:
    """Two-sided normal limit of ``|z|`` with family-wise probability ``row_alpha`` over ``n``."""
    return float(norm.isf(row_alpha / (2.0 * max(n_rows, 1))))


class NodeProblem(Protocol):
    """One estimate's constraints and how to solve on a subset of them."""

    n_rows: int
    n_params: int

    def solve(self, use: np.ndarray, start):
        """``(estimate or None, status, message)`` from the rows where ``use``."""

    def residuals_mm(self, estimate) -> np.ndarray:
        """Signed residuals of every row at ``estimate``, mm, shape (n_rows,)."""

    def sigma_mm(self, estimate) -> np.ndarray:
        """Noise-model standard deviation of every row at ``estimate``, mm, (n_rows,)."""

    # optional: model_bias(estimate, use) -> (delta, mahalanobis2) or None, the shift
    # of the estimate that the rows' predicted systematic error would cause
    # optional: tracked_first_round(start, scale, z_limit) -> None when some row is not
    # an initial inlier at ``start``, else solve(all rows, start)'s result, the
    # residuals at it kept (step 1 and the first solve in one go); a problem that has
    # it also has all_rows_stats(estimate) -> (z, sum z^2, median |z|, sum r^2) of
    # every row at that result (None for any other estimate)


@dataclass
class GateOutcome:
    """What the rejection loop ended with.

    Attributes
    ----------
    estimate : object or None
        The accepted estimate (None unless ``status`` is ok).
    status : Status
    message : str
    use : ndarray of bool, shape (n_rows,)
        The rows of the final solve.
    chi2 : float
        ``sum z^2`` over ``use`` at the final estimate (model sigmas, unscaled).
    dof : int
    z : ndarray, shape (n_rows,) or None
        Normalised residuals (model sigmas, unscaled) of every row.
    robust_variance_factor : float
        ``(1.4826 median |z|)^2`` over ``use``: the variance factor an
        outlier-free estimate would have (NaN without an estimate).
    rounds : int
        Re-solves made.
    """

    estimate: object | None
    status: Status
    message: str
    use: np.ndarray
    chi2: float = float("nan")
    dof: int = 0
    z: np.ndarray | None = None
    robust_variance_factor: float = float("nan")
    rounds: int = 0

    @property
    def variance_factor(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    @property
    def n_used(self) -> int:
        return int(np.count_nonzero(self.use))

    @property
    def n_rejected(self) -> int:
        return int(len(self.use) - np.count_nonzero(self.use))


def _initial_inliers(problem: NodeProblem, start, scale: float, zl: float) -> np.ndarray:
    z0 = np.abs(problem.residuals_mm(start)) / (problem.sigma_mm(start) * np.sqrt(scale))
    s = MAD_TO_SIGMA * median_of(z0)
    use = z0 <= max(zl, 5.0 * s)
    if np.count_nonzero(use) <= problem.n_params:
        use[:] = True
    return use


def _next_inliers(z: np.ndarray, use: np.ndarray, zl: float) -> np.ndarray:
    # beyond the limit, and beyond 3 robust scales of the used rows: an estimate pulled
    # by gross errors spreads their residual over every row, so the rows far beyond the
    # typical one go first, and the limit itself applies once the estimate is clean
    s = MAD_TO_SIGMA * median_of(np.abs(z[use]))
    new = np.abs(z) <= max(zl, 3.0 * s)
    if not np.any(use & ~new):  # nothing used is beyond the limit: drop the worst used row
        new = use.copy()
        new[np.flatnonzero(use)[np.argmax(np.abs(z[use]))]] = False
    return new


def _not_gross(z: np.ndarray, use: np.ndarray, zl: float, gate: GateSettings) -> str:
    """Why the rejected rows are not a minority of gross errors ('' if they are)."""
    n_rej = int(np.count_nonzero(~use))
    if n_rej > gate.max_rejected_share * len(use):
        return f"{n_rej} of {len(use)} constraints rejected: not a minority of gross errors"
    z_rej = np.abs(z[~use])
    n_mild = int(np.count_nonzero(z_rej < gate.gross_factor * zl))
    if n_mild:
        return (
            f"{n_mild} rejected constraints within {gate.gross_factor:g} x the rejection limit: "
            "the model, not a few gross errors, fails"
        )
    return ""


def _accepted(problem, est, use, c2, dof, z, robust_vf, rounds, scale, gate) -> GateOutcome:
    """An estimate that passed the gate: checked against its predicted systematic shift."""
    bias = getattr(problem, "model_bias", None)
    got = bias(est, use) if bias is not None else None
    if got is not None:
        delta, m2 = got
        m2 /= scale
        # with the noise model as given the mode must explain the data; with a variance
        # factor applied (``scale != 1``, e.g. the paper's "without synchronisation" run)
        # the shift only widens the covariance
        if m2 > gate.max_model_bias_sd**2 and scale == 1.0:
            why = (
                f"the mode's approximation of motion shifts the pose by {np.sqrt(m2):.3g} sd "
                f"(> {gate.max_model_bias_sd:g})"
            )
            return GateOutcome(None, Status.DYNAMIC_ERROR, why, use, c2, dof, z, robust_vf, rounds)
        if m2 > 1.0:  # beyond one sd: into the covariance, less a noise-level part
            est.cov_tangent = est.cov_tangent + (1.0 - 1.0 / m2) * np.outer(delta, delta) / scale
    return GateOutcome(est, Status.OK, "", use, c2, dof, z, robust_vf, rounds)


def consensus_start(problem: NodeProblem, gate: GateSettings, scale: float = 1.0, start=None):
    """A cold start outvoted by subsets: the best estimate leaving one transmitter or receiver out.

    For each grouping of the rows the problem offers (``problem.tx`` and
    ``problem.rx``, when they have at least 3 distinct values), the estimate
    is made without each group in turn, and scored on *every* row: the count
    of rows within the rejection limit, then the smaller chi-square over
    them.  A transmitter or receiver whose rows are all off (a biased head, a
    misaligned receiver) pulls the all-rows estimate so that the rejection
    cannot tell good rows from bad; the subset without it explains the rest.
    ``start`` (the refused all-rows estimate) starts each subset solve warm;
    without it they start cold.

    Returns
    -------
    estimate or None
    """
    zl = z_limit(problem.n_rows, gate.row_alpha) * np.sqrt(scale)
    best_key, best = None, None
    for groups in (getattr(problem, "tx", None), getattr(problem, "rx", None)):
        if groups is None:
            continue
        labels = np.unique(groups)
        if len(labels) < 3:
            continue
        for lab in labels:
            use = groups != lab
            if np.count_nonzero(use) <= problem.n_params:
                continue
            est, _, _ = problem.solve(use, start)
            if est is None:
                continue
            z = np.abs(problem.residuals_mm(est) / problem.sigma_mm(est))
            inl = z <= zl
            key = (int(np.count_nonzero(inl)), -float(np.sum(z[inl] ** 2)))
            if best_key is None or key > best_key:
                best_key, best = key, est
    return best


def robust_solve(
    problem: NodeProblem, start, gate: GateSettings = GateSettings(), scale: float = 1.0
) -> GateOutcome:
    """Solve, gate, reject and re-solve (module docstring).

    A cold start (``start`` None) of a single-epoch problem (6 parameters)
    that fails the gate is tried once more from :func:`consensus_start`; the
    clean case costs nothing extra.

    A cold start of a problem that predicts its rows' systematic error
    (``model_bias``: the lag or re-timing remainder of the static sync
    modes) is first solved once on every row; if that fails the gate and
    the predicted error shifts the pose by more than ``max_model_bias_sd``
    (with the noise model as given) and accounts for the misfit (the
    chi-square is at most that of the predicted errors, ``model_error_z``,
    plus the gate's limit; or, with a minority of gross errors among the
    lagged rows, the median ``|z|`` is at most the median predicted one plus
    the rejection limit: a cold start pulled by gross errors is off far more
    than that), the node is refused as inconsistent at once: the misfit is
    the mode's approximation of a moving body, which no rejection of gross
    errors and no consensus can remove (and any pose they reached would be
    refused as a dynamic error).  When the shift is that large but the
    misfit is not accounted for (a transmitter whose every row is off pulls
    the first solve), the same test is made without each transmitter's rows in
    turn, the worst first (:func:`_lagged_without_one_transmitter`).  A node
    that passes is the same as without this step.

    Parameters
    ----------
    problem : NodeProblem
    start : object or None
        Starting estimate (tracked prediction) or None (the problem's own cold start).
    gate : GateSettings
    scale : float
        Variance factor the noise model is multiplied by for the test (1: the
        model as given; the run's factor when it is applied).

    Returns
    -------
    GateOutcome
    """
    last = [None]
    bias = getattr(problem, "model_bias", None)
    predicted_z = getattr(problem, "model_error_z", None)
    if (
        bias is not None
        and predicted_z is not None
        and start is None
        and gate.reject
        and scale == 1.0
        and gate.max_rounds
    ):
        first = _robust_solve(problem, None, replace(gate, max_rounds=0), scale, last)
        if first.status is not Status.INCONSISTENT:
            return first  # as the full loop's first round would end
        got = bias(last[0], first.use) if last[0] is not None else None
        limit = chi2_limit(max(first.dof, 1), gate.alpha)
        explained = _lag_explains(first.z, first.use, first.chi2, limit, predicted_z, gate)
        if got is not None and got[1] > gate.max_model_bias_sd**2 and explained:
            why = _moving_body_why(first.chi2, limit, first.dof, got[1], gate)
            return GateOutcome(
                None, Status.INCONSISTENT, why, first.use, first.chi2, first.dof, first.z,
                first.robust_variance_factor,
            )  # fmt: skip
        if got is not None and got[1] > gate.max_model_bias_sd**2:
            lagged = _lagged_without_one_transmitter(
                problem, gate, first, last[0], bias, predicted_z
            )
            if lagged is not None:
                return lagged
    out = _robust_solve(problem, start, gate, scale, last)
    if out.status is Status.INCONSISTENT and start is None and gate.reject:
        cstart = consensus_start(problem, gate, scale, last[0])
        if cstart is not None:
            again = _robust_solve(problem, cstart, gate, scale, [None])
            if again.status is Status.OK:
                return again
    return out


def _lag_explains(z, use, chi2, limit, predicted_z, gate) -> bool:
    """Whether the rows' predicted systematic errors account for the misfit of an estimate.

    For all of it (``chi2`` at most that of the predicted errors,
    ``predicted_z(use)``, plus the gate's ``limit``), or, with a minority of
    gross errors among lagged rows, for the typical row (median ``|z|`` at most
    the median predicted one plus the rejection limit): a cold start pulled by
    gross errors is off far more than its rows' predicted errors.
    """
    ez = predicted_z(use)
    zu = np.abs(z[use])
    zl = z_limit(len(zu), gate.row_alpha)
    return chi2 <= float(ez @ ez) + limit or float(np.median(zu)) <= float(np.median(ez)) + zl


def _moving_body_why(chi2, limit, dof, shift_sd2, gate, rows: str = "") -> str:
    """The status message of a node refused because the mode's lag explains its misfit."""
    return (
        f"{rows}chi-square {chi2:.3g} > {limit:.3g} ({dof} dof), and the mode's approximation "
        f"of motion shifts the pose by {np.sqrt(shift_sd2):.3g} sd "
        f"(> {gate.max_model_bias_sd:g}): a moving body, not gross errors"
    )


def _lagged_without_one_transmitter(problem, gate, first, est0, bias, predicted_z):
    """The early refusal on the rows of all but one transmitter, or None.

    A transmitter whose every row is off (a misaligned head) pulls the first
    solve ``est0`` of a moving body so far that the predicted lag no longer
    accounts for its misfit.  Each transmitter is left out in turn, the worst
    at ``est0`` first (largest mean ``z^2`` of its rows), and the estimate
    made once more (warm); when such an estimate fails the gate on its rows,
    and the predicted lag accounts for the misfit and shifts it by more than
    ``max_model_bias_sd``, the node is refused as inconsistent: the other
    transmitters alone see a moving body the mode cannot measure.  Otherwise
    None (the full loop follows, unchanged).
    """
    tx = getattr(problem, "tx", None)
    if tx is None or first.z is None:
        return None
    labels, inv = np.unique(tx, return_inverse=True)
    if len(labels) < 3:
        return None
    mean_z2 = np.bincount(inv, first.z**2) / np.bincount(inv)
    for k in np.argsort(-mean_z2, kind="stable"):
        use = inv != k
        if np.count_nonzero(use) <= problem.n_params:
            continue
        est, _, _ = problem.solve(use, est0)
        if est is None:
            continue
        z = problem.residuals_mm(est) / problem.sigma_mm(est)
        dof = int(np.count_nonzero(use)) - problem.n_params
        c2 = float(np.sum(z[use] ** 2))
        limit = chi2_limit(max(dof, 1), gate.alpha)
        if c2 <= limit:
            continue
        got = bias(est, use)
        if got is None or got[1] <= gate.max_model_bias_sd**2:
            continue
        if not _lag_explains(z, use, c2, limit, predicted_z, gate):
            continue
        why = _moving_body_why(
            c2, limit, dof, got[1], gate, f"without transmitter {labels[k]}'s rows: "
        )
        robust_vf = (MAD_TO_SIGMA * median_of(np.abs(z[use]))) ** 2
        return GateOutcome(None, Status.INCONSISTENT, why, use, c2, dof, z, robust_vf)
    return None


def _robust_solve(
    problem: NodeProblem, start, gate: GateSettings, scale: float, last
) -> GateOutcome:
    """:func:`robust_solve` without the consensus; ``last[0]``: the last estimate made."""
    C = problem.n_rows
    zl = z_limit(C, gate.row_alpha)
    use = np.ones(C, dtype=bool)
    first = None
    if start is not None and gate.reject and C > problem.n_params:
        # a problem may do the start's inlier test and the first solve in one go when
        # every row passes (None: it does not, the steps below then)
        quick = getattr(problem, "tracked_first_round", None)
        first = None if quick is None else quick(start, scale, zl)
        if first is None:
            use = _initial_inliers(problem, start, scale, zl * np.sqrt(1.0))
    rounds = 0
    retried_all = False
    while True:
        got = None
        if first is not None:
            (est, status, message), first = first, None
            if est is not None:  # z and its sums over every row, made with the solve
                got = problem.all_rows_stats(est)
        else:
            est, status, message = problem.solve(use, start)
        if est is None:
            if not use.all() and not retried_all:  # the start's inliers did not solve
                use[:] = True
                retried_all = True
                continue
            return GateOutcome(None, Status(status), message, use, rounds=rounds)
        last[0] = est
        if got is not None:  # the quick first round's: every row in use
            z, c2, med_abs_z, _ = got
            n, every, zu = C, True, z
        else:
            z = problem.residuals_mm(est) / problem.sigma_mm(est)
            n = int(np.count_nonzero(use))
            every = n == C  # every row in use (the usual case): z itself, nothing left out
            zu = z if every else z[use]
            c2 = float(np.sum(zu**2))
            med_abs_z = None
        dof = n - problem.n_params
        if dof <= 0:
            return GateOutcome(
                None, Status.TOO_FEW_CONSTRAINTS, f"{n} constraints, no redundancy", use,
                c2, dof, z, rounds=rounds,
            )  # fmt: skip
        if med_abs_z is None:
            med_abs_z = median_of(np.abs(zu))
        robust_vf = (MAD_TO_SIGMA * med_abs_z) ** 2
        limit = scale * chi2_limit(dof, gate.alpha)
        back = None if every else ~use & (np.abs(z) <= zl * np.sqrt(scale))
        if c2 <= limit and back is not None and back.any() and rounds < gate.max_rounds:
            # rows left out by the start (or an earlier round) that the estimate explains
            use = use | back
            start = est
            rounds += 1
            continue
        if c2 <= limit:
            accept = (problem, est, use, c2, dof, z, robust_vf, rounds, scale, gate)
            if rounds == 0 and every:
                return _accepted(*accept)
            # after rejection: the rejected constraints must be a minority of gross errors
            why = _not_gross(z / np.sqrt(scale), use, zl, gate)
            if not why:
                return _accepted(*accept)
            return GateOutcome(None, Status.INCONSISTENT, why, use, c2, dof, z, robust_vf, rounds)
        text = f"chi-square {c2:.3g} > {limit:.3g} ({dof} dof)"
        if not gate.reject:
            return GateOutcome(None, Status.BAD_FIT, text, use, c2, dof, z, robust_vf, rounds)
        if rounds >= gate.max_rounds:
            return GateOutcome(
                None, Status.INCONSISTENT, text + f" after {rounds} rejection rounds", use,
                c2, dof, z, robust_vf, rounds,
            )  # fmt: skip
        new = _next_inliers(z / np.sqrt(scale), use, zl)
        if np.count_nonzero(new) <= problem.n_params:
            return GateOutcome(
                None, Status.INCONSISTENT, text + "; too few constraints left after rejection",
                use, c2, dof, z, robust_vf, rounds,
            )  # fmt: skip
        use = new
        start = est
        rounds += 1
