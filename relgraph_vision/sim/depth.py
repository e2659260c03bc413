"""What the physics world's RGB-D camera gives: one observation (colour, depth, segmentation,
intrinsics, table plane) and a seeded depth-noise model in the spirit of a RealSense D435.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from relgraph_vision.sim._camera import Intrinsics

__all__ = ["D435", "DepthNoise", "Observation"]


@dataclass(frozen=True)
class Observation:
    """One look of the world's camera; every array is pixel for pixel with ``rgb``.

    Attributes
    ----------
    rgb : numpy.ndarray
        uint8 [H, W, 3].
    depth : numpy.ndarray
        float32 [H, W], metres along the optical axis (the camera frame's Z, as a RealSense
        reports), 0 = no reading.
    segmentation : numpy.ndarray
        int32 [H, W]: the truth id (``int(object.id)``) of the object seen at each pixel,
        0 = the table or nothing.
    intrinsics : Intrinsics
        fx, fy, cx, cy in pixels (pixel ``c`` centred at ``c``); a pixel ``(u, v)`` of depth
        ``z`` is the point ``((u - cx) z / fx, (v - cy) z / fy, z)`` of the camera frame
        (x right, y down, z forward).
    table_plane : (float, float, float, float)
        ``(a, b, c, d)``: the table top is ``a X + b Y + c Z + d = 0`` in the camera frame,
        ``(a, b, c)`` its unit normal pointing up.
    view : int
        Which camera pose: 0 is the world's own camera (``observe()``), 1, 2, ... the closer
        looks in the order they were taken (``PhysicsWorld.look``). Give it to ``pick`` with a
        detection made in this image.
    """

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    intrinsics: Intrinsics
    table_plane: tuple[float, float, float, float]
    view: int = 0

    def heights(self) -> np.ndarray:
        """Metres above the table top of the point seen at each pixel (NaN where the depth
        has no reading): :func:`relgraph_vision.geometry.table_heights` of this look."""
        from relgraph_vision.geometry import table_heights

        return table_heights(self.depth, self.intrinsics, self.table_plane)


@dataclass(frozen=True)
class DepthNoise:
    """A stereo depth camera's errors, in the spirit of a RealSense D435, applied to exact depth.

    With ``z`` the exact depth (metres) of a pixel, its reading is

    - 0 (no reading) when ``z`` is outside ``range``, or where the depth jumps by more than
      ``edge_metres`` within the pixel's 3 x 3 neighbourhood (an occlusion edge) with
      probability ``edge_drop``, or where the surface is dark (mean RGB below ``dark``) with
      probability ``dark_drop``, or where the surface is seen at more than ``grazing_degrees``
      from its normal (normals from the exact depth's gradient);
    - else ``z + sigma * z**2 * n``, ``n`` standard normal: a stereo camera's error grows with
      the square of the distance (RMS error = z^2 * subpixel / (focal * baseline); the D435's
      50 mm baseline, ~640 px focal length at 848 x 480 and 0.08 px subpixel accuracy give
      about 2.5 mm at 1 m).

    Random numbers are drawn in one documented order from the generator given to
    :meth:`apply`: ``H x W`` standard normals, then ``H x W`` uniforms for the edge drops, then
    ``H x W`` uniforms for the dark drops.

    Examples
    --------
    >>> z = np.full((4, 4), 0.5, np.float32)
    >>> rgb = np.full((4, 4, 3), 128, np.uint8)
    >>> noisy = DepthNoise().apply(z, rgb, np.random.default_rng(0))
    >>> bool(np.all(np.abs(noisy - 0.5) < 0.01)), noisy.dtype
    (True, dtype('float32'))
    >>> dark = DepthNoise(dark_drop=1.0).apply(z, rgb * 0, np.random.default_rng(0))
    >>> float(dark.max())  # a black surface: no readings
    0.0
    """

    sigma: float = 0.0025  # metres of RMS error per square metre of depth
    range: tuple[float, float] = (0.1, 10.0)  # metres
    edge_metres: float = 0.01
    edge_drop: float = 0.5
    dark: float = 25.0  # mean of R, G, B (0-255)
    dark_drop: float = 0.8
    grazing_degrees: float = 80.0

    def apply(
        self, depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator, intrinsics=None
    ) -> np.ndarray:
        """Noisy float32 depth [H, W] from exact ``depth`` (metres, 0 = nothing) and ``rgb``.

        ``intrinsics`` (fx, fy, cx, cy) give the grazing test its rays; without them the test
        uses a 1-pixel focal length (no grazing drops are then made).
        """
        z = np.asarray(depth, np.float64)
        h, w = z.shape
        normal = rng.standard_normal((h, w))
        u_edge = rng.random((h, w))
        u_dark = rng.random((h, w))
        out = z + self.sigma * z**2 * normal
        valid = (z >= self.range[0]) & (z <= self.range[1])
        # The 3 x 3 max and min (edge pixels repeated): OpenCV's morphology, exact for floats.
        square = np.ones((3, 3), np.uint8)
        jump = cv2.dilate(z, square, borderType=cv2.BORDER_REPLICATE) - cv2.erode(
            z, square, borderType=cv2.BORDER_REPLICATE
        )
        valid &= ~((jump > self.edge_metres) & (u_edge < self.edge_drop))
        brightness = np.asarray(rgb, np.float64).mean(axis=-1)
        valid &= ~((brightness < self.dark) & (u_dark < self.dark_drop))
        if intrinsics is not None:
            valid &= self.incidence(z, intrinsics) <= self.grazing_degrees
        return np.where(valid, out, 0.0).astype(np.float32)

    @staticmethod
    def incidence(depth: np.ndarray, intrinsics) -> np.ndarray:
        """Degrees between each pixel's viewing ray and its surface normal (from the depth's
        gradient; 90 where it cannot be told, at image borders and occlusion edges' far side).

        Examples
        --------
        >>> plane = np.full((5, 5), 0.5)  # a wall facing the camera
        >>> float(DepthNoise.incidence(plane, (100.0, 100.0, 2.0, 2.0))[2, 2])
        0.0
        """
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        z = np.asarray(depth, np.float64)
        h, w = z.shape
        u = np.arange(w, dtype=np.float64)[None, :]
        v = np.arange(h, dtype=np.float64)[:, None]
        pts = ((u - cx) * z / fx, (v - cy) * z / fy, z)
        du = [np.gradient(p, axis=1) for p in pts]
        dv = [np.gradient(p, axis=0) for p in pts]
        n = (  # du x dv, component by component
            du[1] * dv[2] - du[2] * dv[1],
            du[2] * dv[0] - du[0] * dv[2],
            du[0] * dv[1] - du[1] * dv[0],
        )
        norm = np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        length = np.sqrt(pts[0] ** 2 + pts[1] ** 2 + pts[2] ** 2)
        dot = n[0] * pts[0] + n[1] * pts[1] + n[2] * pts[2]
        cos = np.abs(dot / np.maximum(length, 1e-12)) / np.maximum(norm, 1e-12)
        angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
        return np.where((norm > 0) & (z > 0), angle, 90.0)


#: The default noise of the physics world's depth camera.
D435 = DepthNoise()
