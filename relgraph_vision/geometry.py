"""Grasp-rectangle geometry shared by the VMRD reader, the writer, the generator and augmentation,
and heights above the table from a depth image.

Coordinates are pixel indices (pixel ``c`` is centred at ``c``), angles are degrees in (-90, 90].
"""

from __future__ import annotations

import numpy as np

__all__ = ["corners_to_grasps", "grasps_to_corners", "normalize_angle", "table_heights"]


def normalize_angle(theta):
    """Fold grasp angles (degrees) into (-90, 90]; a grasp is symmetric under a half turn.

    Parameters
    ----------
    theta : float or numpy.ndarray
        Angles in degrees, any range.

    Returns
    -------
    float or numpy.ndarray
        The same angles modulo 180, in (-90, 90].

    Examples
    --------
    >>> normalize_angle(-90.0), normalize_angle(135.0), normalize_angle(90.0)
    (90.0, -45.0, 90.0)
    """
    folded = np.mod(np.asarray(theta, dtype=np.float64), 180.0)
    folded = np.where(folded > 90.0, folded - 180.0, folded)
    # np.mod of a tiny negative gives 180.0 - eps, which folds to ~0: both ends stay in range.
    folded = np.where(folded <= -90.0, folded + 180.0, folded)
    return float(folded) if np.ndim(folded) == 0 else folded


def corners_to_grasps(corners: np.ndarray) -> np.ndarray:
    """Decode VMRD grasp rectangles from their four corners.

    The centre is the mean of the corners, ``w`` the length of edge p1→p2, ``h`` the length of
    edge p2→p3 and θ the direction of edge p1→p2 in image coordinates (y down), folded into
    (-90, 90].

    Parameters
    ----------
    corners : numpy.ndarray
        float, shape [G, 8]: ``x1 y1 x2 y2 x3 y3 x4 y4`` per grasp.

    Returns
    -------
    numpy.ndarray
        float32, shape [G, 5]: ``x, y, w, h, theta``.

    Examples
    --------
    >>> corners_to_grasps(np.array([[0, 0, 4, 0, 4, 2, 0, 2]])).tolist()
    [[2.0, 1.0, 4.0, 2.0, 0.0]]
    """
    c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    centre = c.mean(axis=1)
    e1 = c[:, 1] - c[:, 0]
    e2 = c[:, 2] - c[:, 1]
    w = np.hypot(e1[:, 0], e1[:, 1])
    h = np.hypot(e2[:, 0], e2[:, 1])
    theta = normalize_angle(np.degrees(np.arctan2(e1[:, 1], e1[:, 0])))
    out = np.stack([centre[:, 0], centre[:, 1], w, h, np.atleast_1d(theta)], axis=1)
    out = out.astype(np.float32).reshape(-1, 5)
    # Rounding to float32 can turn -89.999999 into -90.0, just outside the range.
    out[:, 4] = np.where(out[:, 4] <= -90.0, out[:, 4] + 180.0, out[:, 4])
    return out


def grasps_to_corners(grasps: np.ndarray) -> np.ndarray:
    """Encode grasps ``x, y, w, h, theta`` as the four VMRD corners (inverse of decoding).

    Parameters
    ----------
    grasps : numpy.ndarray
        float, shape [G, 5].

    Returns
    -------
    numpy.ndarray
        float64, shape [G, 8]: ``x1 y1 x2 y2 x3 y3 x4 y4``, edge p1→p2 of length ``w`` at
        angle θ, edge p2→p3 of length ``h``.

    Examples
    --------
    >>> grasps_to_corners(np.array([[2.0, 1.0, 4.0, 2.0, 0.0]])).round(6).tolist()
    [[0.0, 0.0, 4.0, 0.0, 4.0, 2.0, 0.0, 2.0]]
    """
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 5)
    t = np.radians(g[:, 4])
    u = np.stack([np.cos(t), np.sin(t)], axis=1) * (g[:, 2:3] / 2)
    v = np.stack([-np.sin(t), np.cos(t)], axis=1) * (g[:, 3:4] / 2)
    c = g[:, :2]
    pts = np.stack([c - u - v, c + u - v, c + u + v, c - u + v], axis=1)
    return pts.reshape(-1, 8)


def table_heights(depth, intrinsics, table_plane) -> np.ndarray:
    """The height above the table of the point seen at each pixel of a depth image.

    Parameters
    ----------
    depth : array_like
        [H, W] metres along the optical axis (the camera frame's Z), 0 (or less, or not
        finite) where there is no reading.
    intrinsics : (float, float, float, float)
        ``fx, fy, cx, cy`` in pixels: pixel ``(u, v)`` of depth ``z`` is the camera-frame
        point ``((u - cx) z / fx, (v - cy) z / fy, z)`` (x right, y down, z forward).
    table_plane : (float, float, float, float)
        ``(a, b, c, d)``: the table top is ``a X + b Y + c Z + d = 0`` in the camera frame,
        ``(a, b, c)`` its unit normal pointing up (away from the table, towards the camera).

    Returns
    -------
    numpy.ndarray
        float64 [H, W]: metres above the table top (negative below it), NaN where there is
        no reading.

    Raises
    ------
    ValueError
        If ``depth`` is not 2-D, ``intrinsics`` not four numbers with non-zero focal lengths,
        or ``table_plane`` not four numbers with a unit normal.

    Examples
    --------
    A camera 1 m above the table looking straight down sees a 10 cm block:

    >>> depth = np.full((2, 3), 1.0); depth[0, 0] = 0.9; depth[1, 2] = 0.0
    >>> table_heights(depth, (100.0, 100.0, 1.0, 0.5), (0.0, 0.0, -1.0, 1.0)).round(3)
    array([[0.1, 0. , 0. ],
           [0. , 0. , nan]])
    """
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth: expected a 2-D array [H, W], got shape {z.shape}")
    try:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        a, b, c, d = (float(v) for v in table_plane)
    except (TypeError, ValueError):
        raise ValueError(
            f"intrinsics and table_plane must be four numbers each; got {intrinsics!r} and "
            f"{table_plane!r}"
        ) from None
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx != 0 and fy != 0):
        raise ValueError(f"intrinsics: finite fx, fy, cx, cy with fx, fy != 0; got {intrinsics!r}")
    if not (np.isfinite([a, b, c, d]).all() and abs(np.hypot(np.hypot(a, b), c) - 1.0) < 1e-3):
        raise ValueError(f"table_plane: (a, b, c) must be a unit normal; got {table_plane!r}")
    height, width = z.shape
    u = np.arange(width, dtype=np.float64)[None, :]
    v = np.arange(height, dtype=np.float64)[:, None]
    out = (a * (u - cx) / fx + b * (v - cy) / fy + c) * z + d
    out[~(np.isfinite(z) & (z > 0))] = np.nan
    return out
