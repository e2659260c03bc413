"""Image input and output shared by the inference API, the pictures and the simulated worlds.

``relgraph_vision.load_image`` (also ``relgraph_vision.api.load_image``) is the name most callers use;
``load_depth`` and ``check_depth`` are the depth image's (metres, aligned with the colour image).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from relgraph.guard import InputError, debug_enabled, quiet_stderr, write_atomic

__all__ = [
    "MAX_DEPTH_METRES",
    "ImageLike",
    "check_depth",
    "describe",
    "load_depth",
    "load_image",
    "write_rgb",
]

#: The farthest depth reading taken for metres; more looks like millimetres (a tabletop scene
#: is within 2 m of the camera).
MAX_DEPTH_METRES = 20.0

#: What ``detect`` accepts as one image.
ImageLike = str | os.PathLike | np.ndarray


def describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"a {value.dtype} array of shape {value.shape}"
    return f"a {type(value).__module__}.{type(value).__qualname__}".replace("builtins.", "")


def load_image(image: ImageLike) -> np.ndarray:
    """Return ``image`` as a contiguous uint8 RGB array of shape (H, W, 3).

    Parameters
    ----------
    image : str, os.PathLike or numpy.ndarray
        A path to an image file OpenCV can decode (PNG, JPEG, ...; read as RGB), or a uint8
        array in RGB channel order: (H, W, 3). Grayscale (H, W) or (H, W, 1) is repeated to
        three channels; RGBA (H, W, 4) drops its alpha channel. Arrays are not copied when
        already in this form.

    Returns
    -------
    numpy.ndarray
        uint8, shape (H, W, 3), RGB.

    Raises
    ------
    TypeError
        If ``image`` is neither a path nor an array, or the array is not uint8.
    ValueError
        If the array is empty or has another shape.
    FileNotFoundError, OSError
        If the file is missing, empty, a folder, or not an image OpenCV can decode.

    Examples
    --------
    >>> load_image(np.zeros((4, 6), np.uint8)).shape
    (4, 6, 3)
    >>> load_image(np.zeros((4, 6, 4), np.uint8)).shape
    (4, 6, 3)
    >>> load_image(np.zeros((4, 6, 3), np.float32))
    Traceback (most recent call last):
    ...
    TypeError: image array must have dtype uint8 (RGB, 0-255); got a float32 array of shape (4, 6, 3)
    """
    if isinstance(image, (str, os.PathLike)):
        return _read_image(Path(image))
    if not isinstance(image, np.ndarray):
        hint = " (convert it with numpy.asarray first)" if hasattr(image, "__array__") else ""
        raise TypeError(
            "image must be a file path or a numpy uint8 array (H, W, 3) in RGB; "
            f"got {describe(image)}{hint}"
        )
    if image.dtype != np.uint8:
        raise TypeError(f"image array must have dtype uint8 (RGB, 0-255); got {describe(image)}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(
            "image array must have shape (H, W, 3) RGB, (H, W, 4) RGBA, or (H, W) / (H, W, 1) "
            f"grayscale; got {describe(image)}"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image is empty: got {describe(image)}")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.shape[2] == 4:
        image = image[:, :, :3]
    return np.ascontiguousarray(image)


def _read_image(path: Path) -> np.ndarray:
    import cv2

    if not path.exists():
        raise FileNotFoundError(f"no image file at '{path}'")
    if path.is_dir():
        raise IsADirectoryError(f"'{path}' is a folder, not an image file")
    # np.fromfile + imdecode (not imread) so non-ASCII paths work on every platform
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0:
        raise OSError(f"image file '{path}' is empty")
    with quiet_stderr(show=debug_enabled()):  # libpng and OpenCV warn on fd 2, not sys.stderr
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if bgr is None:
        raise OSError(f"cannot read '{path}': not an image file OpenCV can decode")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_rgb(path: str | Path, image: np.ndarray, name: str) -> None:
    """Write an RGB uint8 image with OpenCV, whole or not at all; ``name`` starts the message.

    The image is encoded in memory and written through :func:`relgraph.guard.write_atomic`
    (a temporary file, flushed, renamed; a write-protected file refused).
    """
    import cv2

    suffix = Path(path).suffix or ".png"
    with quiet_stderr(show=debug_enabled()):
        try:
            written, data = cv2.imencode(suffix, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        except cv2.error:
            written = False
    if not written:
        raise OSError(f"{name}: OpenCV could not write it (use .png or .jpg)")
    try:
        write_atomic(path, data.tobytes())
    except InputError as err:
        raise OSError(f"{name}: {str(err).removeprefix(f'{path}: ')}") from err


def check_depth(depth: Any, image_shape: Sequence[int]) -> np.ndarray | None:
    """Check a depth image aligned with the RGB image: float [H, W] metres, NaN or 0 = no reading.

    Parameters
    ----------
    depth : array-like or None
        float [H, W] (or [H, W, 1]) metres along the optical axis; a numpy array or tensor.
    image_shape : sequence of int
        The image's shape, (H, W, ...).

    Returns
    -------
    numpy.ndarray or None
        float32 [H, W]; None for None.

    Raises
    ------
    relgraph.guard.InputError
        A ``ValueError``: not [H, W] of the image, integers (millimetres?), values above
        ``MAX_DEPTH_METRES`` (millimetres as floats?), or a negative or infinite value.

    Examples
    --------
    >>> check_depth(np.full((4, 6), 0.5), (4, 6, 3)).shape
    (4, 6)
    >>> check_depth(np.ones((4, 5)), (4, 6, 3))
    Traceback (most recent call last):
    ...
    relgraph.guard.InputError: depth must be [H, W] = [4, 6] metres aligned with the image; got (4, 5)
    """
    if depth is None:
        return None
    if hasattr(depth, "is_floating_point"):  # a torch tensor
        floating = depth.is_floating_point()
    else:
        floating = not hasattr(depth, "dtype") or np.issubdtype(depth.dtype, np.floating)
    if not floating:
        raise InputError(
            f"depth must be float metres; got {str(depth.dtype).removeprefix('torch.')} values "
            "(a 16-bit PNG holds millimetres: read it with relgraph_vision.load_depth)"
        )
    try:
        array = np.asarray(depth, dtype=np.float32)
    except (TypeError, ValueError) as err:
        raise InputError(f"depth must be a float array of metres: {err}") from err
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    height, width = int(image_shape[0]), int(image_shape[1])
    if array.shape != (height, width):
        raise InputError(
            f"depth must be [H, W] = [{height}, {width}] metres aligned with the image; "
            f"got {array.shape}"
        )
    if np.isinf(array).any() or (array < 0).any():
        raise InputError("depth holds a negative or infinite value; use NaN or 0 for no reading")
    top = float(np.nanmax(array, initial=0.0))
    if top > MAX_DEPTH_METRES:
        raise InputError(
            f"depth holds {top:g}, more than {MAX_DEPTH_METRES:g} m: that looks like "
            "millimetres; depth is in metres (divide by 1000)"
        )
    return array


def load_depth(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a depth image file: a one-channel 16-bit PNG of millimetres, 0 = no reading.

    That is what ``relgraph-vision synth`` writes in ``depth/`` and what RGB-D cameras
    (RealSense, Azure Kinect) save.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    numpy.ndarray
        float32 [H, W] metres, 0 where there is no reading.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    relgraph.guard.InputError
        A ``ValueError``, if the file is not a one-channel 16-bit image.

    Examples
    --------
    >>> import tempfile, cv2
    >>> path = os.path.join(tempfile.mkdtemp(), "depth.png")
    >>> _ = cv2.imwrite(path, np.array([[500, 0], [1250, 65535]], np.uint16))
    >>> load_depth(path).tolist()
    [[0.5, 0.0], [1.25, 65.53500366210938]]
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"depth image '{path}' does not exist")
    array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise InputError(f"depth image '{path}': OpenCV cannot read it")
    if array.ndim != 2 or array.dtype != np.uint16:
        kind = f"{array.dtype} with {1 if array.ndim == 2 else array.shape[2]} channel(s)"
        raise InputError(
            f"depth image '{path}' is {kind}; expected a one-channel 16-bit PNG of millimetres"
        )
    return array.astype(np.float32) / np.float32(1000.0)
