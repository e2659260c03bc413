"""The physics world's camera: an oblique view like VMRD's, its light, and exact projection.

Pixel coordinates follow relgraph_vision.geometry: pixel ``c`` is centred at ``c``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

__all__ = [
    "AZIMUTH",
    "CLIP",
    "DISTANCE_MARGIN",
    "ELEVATION",
    "FOV",
    "Camera",
    "Intrinsics",
    "draw_camera",
]

#: Elevation of the camera above the table plane, degrees (90 = straight down).
ELEVATION = (50.0, 80.0)
#: Azimuth around the pile, degrees.
AZIMUTH = (0.0, 360.0)
#: Distance, as a multiple of the distance at which the pile area just fills the view.
DISTANCE_MARGIN = (1.05, 1.3)
#: Vertical field of view, degrees.
FOV = 45.0
#: Near and far clipping planes, metres along the optical axis.
CLIP = (0.02, 4.0)


class Intrinsics(NamedTuple):
    """Pinhole intrinsics in pixels: a point (X, Y, Z) of the camera frame (x right, y down,
    z forward; OpenCV's) is seen at ``u = fx X / Z + cx``, ``v = fy Y / Z + cy``, with pixel
    ``c`` centred at ``c``."""

    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Camera:
    """Where the camera looks from, and the light.

    Parameters
    ----------
    target : (float, float, float)
        Point looked at, metres.
    distance, elevation, azimuth : float
        Metres from ``target``; degrees above the table; degrees around it.
    height, width : int
        Image size in pixels.
    fov : float
        Vertical field of view, degrees.
    light : (float, float, float)
        Direction towards the light (unit), for shading and shadows.
    ambient, diffuse, specular : float
        TinyRenderer light coefficients.
    """

    target: tuple[float, float, float]
    distance: float
    elevation: float
    azimuth: float
    height: int
    width: int
    fov: float = FOV
    light: tuple[float, float, float] = (0.3, 0.3, 0.9)
    ambient: float = 0.6
    diffuse: float = 0.4
    specular: float = 0.1

    @property
    def eye(self) -> np.ndarray:
        """Camera position, metres."""
        e, a = math.radians(self.elevation), math.radians(self.azimuth)
        offset = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        return np.asarray(self.target) + self.distance * offset

    def matrices(self) -> tuple[list[float], list[float]]:
        """PyBullet view and projection matrices (column-major, 16 floats each)."""
        view, proj = self._matrices
        return view.T.reshape(-1).tolist(), proj.T.reshape(-1).tolist()

    @cached_property
    def _matrices(self) -> tuple[np.ndarray, np.ndarray]:
        eye = self.eye
        forward = np.asarray(self.target) - eye
        forward /= np.linalg.norm(forward)
        # Up: the image's upward direction is away from the camera along the table.
        up = np.array([0.0, 0.0, 1.0]) - forward * forward[2]
        up /= np.linalg.norm(up)
        side = np.cross(forward, up)
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = side, up, -forward
        view[:3, 3] = -view[:3, :3] @ eye
        near, far = CLIP
        f = 1.0 / math.tan(math.radians(self.fov) / 2)
        aspect = self.width / self.height
        proj = np.zeros((4, 4))
        proj[0, 0], proj[1, 1] = f / aspect, f
        proj[2, 2], proj[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
        proj[3, 2] = -1.0
        return view, proj

    @property
    def intrinsics(self) -> Intrinsics:
        """fx, fy, cx, cy of the rendered images (they depend on the image size and ``fov`` only).

        PyBullet's TinyRenderer samples pixel ``(u, v)`` at normalised device coordinates
        ``(2u / W - 1, 1 - 2(v + 1) / H)``, so the principal point is ``(W / 2, H / 2 - 1)``
        (measured: table pixels back-projected with it lie on the table plane within 0.001 mm).
        :meth:`project` keeps the generator's older convention, half a pixel from it.

        Examples
        --------
        >>> cam = Camera((0, 0, 0), 0.5, 60.0, 0.0, 64, 64)
        >>> [round(v, 2) for v in cam.intrinsics]
        [77.25, 77.25, 32.0, 31.0]
        """
        f = self.height / 2 / math.tan(math.radians(self.fov) / 2)
        return Intrinsics(f, f, self.width / 2, self.height / 2 - 1.0)

    @property
    def rotation(self) -> np.ndarray:
        """float [3, 3]: world directions to the camera frame of :class:`Intrinsics`."""
        view, _ = self._matrices
        return view[:3, :3] * np.array([[1.0], [-1.0], [-1.0]])  # OpenGL's y up, z back

    @property
    def table_plane(self) -> tuple[float, float, float, float]:
        """The table top (world ``z = 0``) in the camera frame: ``(a, b, c, d)`` with
        ``a X + b Y + c Z + d = 0``, ``(a, b, c)`` the unit normal pointing up from the table.

        Examples
        --------
        >>> cam = Camera((0, 0, 0), 0.5, 90.0, 0.0, 64, 64)
        >>> [round(v, 3) + 0.0 for v in cam.table_plane]
        [0.0, 0.0, -1.0, 0.5]
        """
        n = self.rotation @ np.array([0.0, 0.0, 1.0])
        return (float(n[0]), float(n[1]), float(n[2]), float(self.eye[2]))

    def depth(self, buffer: np.ndarray) -> np.ndarray:
        """An OpenGL depth buffer (in [0, 1]) as float32 metres along the optical axis; pixels
        at the far plane (nothing seen) are 0."""
        near, far = CLIP
        d = np.asarray(buffer, np.float64)
        z = far * near / (far - (far - near) * d)
        return np.where(d < 1.0, z, 0.0).astype(np.float32)

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points float [N, 3] -> pixel coordinates float [N, 2] (x right, y down)."""
        view, proj = self._matrices
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        clip = pts @ (proj @ view)[:, :3].T + (proj @ view)[:, 3]
        ndc = clip[:, :2] / clip[:, 3:4]
        x = (ndc[:, 0] + 1) / 2 * self.width - 0.5
        y = (1 - ndc[:, 1]) / 2 * self.height - 0.5
        return np.stack([x, y], axis=1)


def draw_camera(
    rng: np.random.Generator,
    centre: tuple[float, float, float],
    radius: float,
    height: int,
    width: int,
) -> Camera:
    """An oblique camera looking at ``centre`` from a distance that fits a disc of ``radius``.

    Examples
    --------
    >>> cam = draw_camera(np.random.default_rng(0), (0, 0, 0), 0.15, 64, 64)
    >>> bool(ELEVATION[0] <= cam.elevation <= ELEVATION[1]), cam.project([(0, 0, 0)]).round(1).tolist()
    (True, [[31.5, 31.5]])
    """
    half = math.radians(FOV) / 2 * min(1.0, width / height)
    distance = radius / math.tan(half) * rng.uniform(*DISTANCE_MARGIN)
    t = rng.uniform(0, 2 * np.pi)
    up = math.radians(rng.uniform(35, 75))
    light = (math.cos(up) * math.cos(t), math.cos(up) * math.sin(t), math.sin(up))
    return Camera(
        target=tuple(float(c) for c in centre),
        distance=float(distance),
        elevation=float(rng.uniform(*ELEVATION)),
        azimuth=float(rng.uniform(*AZIMUTH)),
        height=int(height),
        width=int(width),
        light=light,
        ambient=float(rng.uniform(0.5, 0.7)),
        diffuse=float(rng.uniform(0.35, 0.55)),
        specular=float(rng.uniform(0.0, 0.2)),
    )
