"""Rotation conversions, all through :class:`scipy.spatial.transform.Rotation`.

Euler convention (paper 000, section 3.1, and both data specs)::

    R = Rz(rz) @ Ry(ry) @ Rx(rx)        # scipy: Rotation.from_euler("ZYX", [rz, ry, rx])

Angles are radians.  Quaternions are written scalar first: ``quat_wxyz``.
Every function accepts a single rotation or a stack (leading dimension N).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def R_from_euler_zyx(rx_rad, ry_rad, rz_rad) -> np.ndarray:
    """Rotation matrix ``Rz(rz) @ Ry(ry) @ Rx(rx)``.

    Parameters
    ----------
    rx_rad, ry_rad, rz_rad : float or array_like, shape (N,)
        Angles about x, y and z, radians.

    Returns
    -------
    R : ndarray, shape (3, 3) or (N, 3, 3)
    """
    angles = np.stack(np.broadcast_arrays(rz_rad, ry_rad, rx_rad), axis=-1).astype(float)
    return Rotation.from_euler("ZYX", angles).as_matrix()


def euler_zyx_from_R(R) -> np.ndarray:
    """Angles ``(rx, ry, rz)`` of ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``.

    Parameters
    ----------
    R : array_like, shape (3, 3) or (N, 3, 3)

    Returns
    -------
    rxryrz_rad : ndarray, shape (3,) or (N, 3)
        ``ry`` lies in [-pi/2, pi/2]; ``rx`` and ``rz`` in (-pi, pi].
    """
    zyx = Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler("ZYX")
    return zyx[..., ::-1].copy()


def quat_wxyz_from_R(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0, shape (4,) or (N, 4)."""
    q = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat(canonical=True, scalar_first=True)
    return q


def quat_wxyz_and_euler_zyx_from_R(R) -> tuple[np.ndarray, np.ndarray]:
    """Both :func:`quat_wxyz_from_R` and :func:`euler_zyx_from_R` from one conversion.

    The same values as the two calls, from one ``Rotation.from_matrix`` (the
    costly step) instead of two: a stream message carries both per pose.  A
    matrix that passes scipy's own test (determinant > 0, ``R R^T`` within
    ``isclose(atol=1e-12)`` of the identity: our solvers' rotations) skips that
    test's array machinery, about ten times faster for one matrix; scipy would
    use it unchanged.  Any other matrix goes through scipy's orthogonalisation.
    A stack (N, 3, 3) is tested matrix by matrix and converted in one call per
    kind (scipy's cost is mostly per call, not per matrix: the live service
    converts the poses of all bodies of a node at once); each matrix gets the
    values it gets alone, to the bit.

    Parameters
    ----------
    R : array_like, shape (3, 3) or (N, 3, 3)

    Returns
    -------
    quat_wxyz : ndarray, shape (4,) or (N, 4)
    rxryrz_rad : ndarray, shape (3,) or (N, 3)
    """
    M = np.asarray(R, dtype=float)
    if M.ndim != 3 or M.shape[1:] != (3, 3) or len(M) == 0:
        return _quat_and_euler(M, M.shape == (3, 3) and bool(_passes_scipy_test(M[None])[0]))
    valid = _passes_scipy_test(M)
    if valid.all() or not valid.any():
        return _quat_and_euler(M, bool(valid[0]))
    quat, euler = np.empty((len(M), 4)), np.empty((len(M), 3))
    quat[valid], euler[valid] = _quat_and_euler(M[valid], True)
    quat[~valid], euler[~valid] = _quat_and_euler(M[~valid], False)
    return quat, euler


def _passes_scipy_test(M: np.ndarray) -> np.ndarray:
    """Per matrix of a stack (N, 3, 3): determinant > 0 and ``M M^T`` within scipy's
    ``isclose(atol=1e-12)`` of the identity; shape (N,) of bool (one compiled pass:
    the numpy form cost five array calls per node in the live service)."""
    from dockpose.geometry.so3 import passes_rotation_test

    return passes_rotation_test(M)


def _quat_and_euler(M: np.ndarray, valid: bool) -> tuple[np.ndarray, np.ndarray]:
    rot = Rotation.from_matrix(M, assume_valid=valid)
    return rot.as_quat(canonical=True, scalar_first=True), rot.as_euler("ZYX")[..., ::-1].copy()


def R_from_quat_wxyz(quat_wxyz) -> np.ndarray:
    """Rotation matrix from a quaternion written (w, x, y, z); shape (3, 3) or (N, 3, 3)."""
    return Rotation.from_quat(np.asarray(quat_wxyz, dtype=float), scalar_first=True).as_matrix()


def R_from_rotvec(rotvec_rad) -> np.ndarray:
    """Rotation matrix from a rotation vector (axis * angle, rad); (3,) -> (3, 3)."""
    return Rotation.from_rotvec(np.asarray(rotvec_rad, dtype=float)).as_matrix()


def rotvec_from_R(R) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of a rotation matrix; (3, 3) -> (3,)."""
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


def R_nearest_from_matrix(M) -> np.ndarray:
    """The proper rotation nearest (Frobenius) to a 3x3 matrix.

    Used to project a linear (12-unknown) estimate onto SO(3).  Solved by SVD
    with the determinant fixed to +1.

    Parameters
    ----------
    M : array_like, shape (3, 3)

    Returns
    -------
    R : ndarray, shape (3, 3), ``R.T @ R = I``, ``det R = +1``
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt
