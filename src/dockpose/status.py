"""The one status vocabulary of dockpose.

Every pose that dockpose reports, in a poses file, a stream message or a
result object, carries one of these statuses. Only :attr:`Status.OK` has pose
fields; every other status keeps its row (or message) with empty pose fields
and says why. A controller acts on the status, so the values are part of the
file and stream interface (``docs/formats.md``): a member's value is never
renamed, only added.

:class:`Status` is a :class:`enum.StrEnum`, so a member compares equal to its
string value and is written to files as that string.
"""

from __future__ import annotations

from enum import StrEnum


class Status(StrEnum):
    """Why a pose is, or is not, reported.

    Shared by both chains
    ---------------------
    OK
        Measured; the residuals passed the consistency test against the noise
        model and the covariance is the one that test supports.
    NO_DATA
        Nothing was observed for this epoch or frame.
    TOO_FEW_CONSTRAINTS
        Observations exist but fewer than the six degrees of freedom need.
    DEGENERATE_GEOMETRY
        Enough observations, but they do not fix the pose (rank deficient).
    NOT_CONVERGED
        The iterative solver did not converge.
    INCONSISTENT
        The solver converged, but the residuals fail the chi-square test of the
        noise model even after gross-error rejection: the pose is not trusted.
    NO_INITIAL_VALUE
        No initial value could be formed (e.g. no consensus among subsets).

    wMPS
    ----
    BAD_FIT
        The residuals fail the chi-square test of the noise model and
        gross-error rejection was switched off (``wmps solve --no-reject``).
    DYNAMIC_ERROR
        The residuals pass, but the sync mode's approximation of motion (hits
        taken as simultaneous, a Lagrange re-timing), predicted from the
        angle series' own rates, would shift the pose by more than the gate's
        bound in standard deviations: a moving body in a mode that ignores
        its motion (use ``--sync motion``).

    Vision
    ------
    INCONSISTENT_VERTICES_ACTIVE, INCONSISTENT_VERTICES_PASSIVE
        That mechanism's vertex residuals fail the chi-square test of their
        modelled noise, also after leaving out any one petal or vertex.
    OUTSIDE_DOCKING_CONDITIONS
        The tests passed, but the measured ``P2A`` lies outside the initial
        docking conditions around ``p*`` (with slack): a wrong lock (e.g. a
        symmetric or mirrored fit), not a measurement.
    IMPRECISE
        The tests passed, but the pose's standard deviations exceed the
        configured limits: a first-order covariance is not trusted that far
        from its linearisation point.

    Live stream
    -----------
    LATE
        The live service fell behind its input and did not solve this epoch or
        frame within its lag bound; no pose (a recording re-solves it offline).
    """

    # --- shared ---
    OK = "ok"
    NO_DATA = "no_data"
    TOO_FEW_CONSTRAINTS = "too_few_constraints"
    DEGENERATE_GEOMETRY = "degenerate_geometry"
    NOT_CONVERGED = "not_converged"
    INCONSISTENT = "inconsistent"
    NO_INITIAL_VALUE = "no_initial_value"

    # --- wMPS ---
    BAD_FIT = "bad_fit"
    DYNAMIC_ERROR = "dynamic_error"

    # --- vision (per mechanism: see :func:`for_mechanism`) ---
    ROI_OUTSIDE_IMAGE = "roi_outside_image"
    TOO_FEW_VERTICES_ACTIVE = "too_few_vertices_active"
    TOO_FEW_VERTICES_PASSIVE = "too_few_vertices_passive"
    PNP_FAILED_ACTIVE = "pnp_failed_active"
    PNP_FAILED_PASSIVE = "pnp_failed_passive"
    INCONSISTENT_VERTICES_ACTIVE = "inconsistent_vertices_active"
    INCONSISTENT_VERTICES_PASSIVE = "inconsistent_vertices_passive"
    RELATIVE_FAILED = "relative_failed"
    OUTSIDE_DOCKING_CONDITIONS = "outside_docking_conditions"
    IMPRECISE = "imprecise"

    # --- live stream ---
    LATE = "late"

    @property
    def ok(self) -> bool:
        """True only for :attr:`OK`."""
        return self is Status.OK


def for_mechanism(base: str, mechanism: str) -> Status:
    """The per-mechanism vision status ``<base>_<mechanism>``.

    Parameters
    ----------
    base : str
        A per-mechanism failure such as ``"too_few_vertices"``.
    mechanism : str
        ``"active"`` or ``"passive"``.

    Returns
    -------
    Status
        The member whose value is ``f"{base}_{mechanism}"``.

    Raises
    ------
    ValueError
        If no such status exists (a programming error, not bad input).
    """
    return Status(f"{base}_{mechanism}")
