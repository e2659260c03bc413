"""Tests of relgraph_vision.images: image loading lives apart from the API and the pictures."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np

import relgraph_vision
from relgraph_vision import api, images

PACKAGE = Path(relgraph_vision.__file__).resolve().parent


def _imported_modules(path: Path) -> set[str]:
    """Every module an ``import`` or ``from ... import`` anywhere in ``path`` names."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def test_draw_and_image_import_no_api():
    """Neither draw.py nor images.py imports relgraph_vision.api, so api <-> draw is no circle."""
    for name in ("draw.py", "images.py"):
        assert "relgraph_vision.api" not in _imported_modules(PACKAGE / name), name


def test_importing_draw_leaves_api_unloaded():
    """``import relgraph_vision.draw`` in a fresh interpreter does not load relgraph_vision.api."""
    code = (
        "import sys, relgraph_vision.draw\n"
        "assert 'relgraph_vision.api' not in sys.modules, 'api was imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_public_names_still_point_at_the_loader():
    """relgraph_vision.load_image and relgraph_vision.api.load_image are the one loader."""
    assert relgraph_vision.load_image is images.load_image is api.load_image
    assert api.load_image(np.zeros((2, 3), np.uint8)).shape == (2, 3, 3)


def test_write_rgb_round_trips_through_load_image(tmp_path):
    """An RGB array written by write_rgb reads back unchanged (PNG, channel order kept)."""
    image = np.zeros((4, 5, 3), np.uint8)
    image[..., 0] = 200  # red
    images.write_rgb(tmp_path / "red.png", image, "red.png")
    assert (images.load_image(tmp_path / "red.png") == image).all()
