"""Tests of relgraph.Mask: COCO run-length encoding of visible masks, and SceneObject.mask."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import relgraph
from relgraph import Mask, Scene, SceneObject


@given(arrays(bool, st.tuples(st.integers(0, 9), st.integers(0, 9))))
def test_array_round_trip(mask: np.ndarray) -> None:
    """from_array then to_array gives the array back; counts sum to h * w; area counts pixels."""
    encoded = Mask.from_array(mask)
    assert encoded.size == mask.shape and sum(encoded.counts) == mask.size
    assert np.array_equal(encoded.to_array(), mask) and encoded.area == int(mask.sum())
    assert Mask.model_validate_json(encoded.model_dump_json()) == encoded


def test_counts_are_column_major_from_a_run_of_zeros() -> None:
    """The layout is pycocotools': down each column in turn, the first run counting zeros."""
    mask = np.array([[1, 1, 0], [0, 1, 0]])
    assert Mask.from_array(mask).counts == (0, 1, 1, 2, 2)  # 1 0 | 1 1 | 0 0
    assert Mask.from_array(np.ones((2, 2))).counts == (0, 4)


def test_bad_masks_are_refused() -> None:
    """Counts that do not cover the image, negative runs and non-2-D arrays are errors."""
    with pytest.raises(ValueError, match="counts sum to 5, not height \\* width = 6"):
        Mask(size=(2, 3), counts=(2, 3))
    with pytest.raises(ValueError):
        Mask(size=(1, 1), counts=(2, -1))
    with pytest.raises(relgraph.SceneError, match="2-D"):
        Mask.from_array(np.zeros((2, 2, 2)))


def test_objects_without_a_mask_keep_their_json() -> None:
    """mask is absent from the JSON of an object without one, so older Scene JSON is unchanged;
    one with a mask round-trips."""
    plain = SceneObject(id="a", label="box")
    assert "mask" not in json.loads(plain.model_dump_json())
    masked = plain.model_copy(update={"mask": Mask.from_array(np.eye(3, dtype=bool))})
    scene = Scene(objects=(masked,))
    back = Scene.model_validate_json(scene.model_dump_json())
    assert np.array_equal(back.objects[0].mask.to_array(), np.eye(3, dtype=bool))


def test_from_matrix_takes_masks() -> None:
    """Scene.from_matrix(masks=...) puts each mask on its object; a wrong count is an error."""
    m = np.zeros((2, 2, 3))
    m[..., 2] = 1.0
    masks = [Mask.from_array(np.ones((2, 2))), None]
    scene = Scene.from_matrix(["box", "tape"], m, masks=masks)
    assert scene.objects[0].mask.area == 4 and scene.objects[1].mask is None
    with pytest.raises(relgraph.SceneError, match="masks: 1 entries, expected 2"):
        Scene.from_matrix(["box", "tape"], m, masks=masks[:1])
