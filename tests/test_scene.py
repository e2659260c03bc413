"""Tests of the scene models: validation errors naming the entry, from_matrix, to_matrix, JSON."""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from relgraph import (
    Grasp,
    Relation,
    RelationProbs,
    RelGraphError,
    Scene,
    SceneError,
    SceneObject,
    TargetNotFoundError,
)
from relgraph.testing import consistent_scenes, noisy_scenes

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tape.json"
THREE = [{"id": i, "label": i} for i in ("box", "tape", "toothpaste")]


def _pile_matrix(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = rng.dirichlet((1.0, 1.0, 1.0), size=(n, n))
    m[rng.random((n, n)) < 0.3] = (0.0, 0.0, 1.0)
    return m


def _averaged(m: np.ndarray) -> np.ndarray:
    avg = (m + m.transpose(1, 0, 2)[:, :, [1, 0, 2]]) / 2
    avg[np.arange(len(m)), np.arange(len(m))] = (0.0, 0.0, 1.0)
    return avg


def test_unknown_object_error_names_relation_and_lists_objects():
    """An unknown id raises SceneError naming the relation, the id and the objects."""
    relations = [{"subject": "box", "object": "tape", "kind": "on"}] * 3
    relations.append({"subject": "box", "object": "tpae", "kind": "on"})
    with pytest.raises(SceneError) as err:
        Scene(objects=THREE, relations=relations)
    assert str(err.value) == (
        "relation #3 ('box' on 'tpae'): unknown object 'tpae'; objects are box, tape, toothpaste"
    )


def test_scene_error_is_a_value_error_and_a_relgraph_error():
    """SceneError can be caught as ValueError or RelGraphError."""
    with pytest.raises(ValueError):
        Scene(objects=[{"id": "a", "label": "x"}, {"id": "a", "label": "y"}])
    assert issubclass(SceneError, RelGraphError)


def test_duplicate_object_id_is_named():
    """Duplicate ids name both entries."""
    with pytest.raises(SceneError, match=r"object #1 \('a'\): duplicate id, also object #0"):
        Scene(objects=[{"id": "a", "label": "x"}, {"id": "a", "label": "y"}])


def test_self_relation_is_rejected():
    """A relation of an object with itself is an error naming it."""
    with pytest.raises(
        SceneError, match=r"relation #0 \('box' on 'box'\): an object cannot relate"
    ):
        Scene(objects=THREE, relations=[{"subject": "box", "object": "box", "kind": "on"}])


@pytest.mark.parametrize(
    ("probs", "field"),
    [
        ({"on": float("nan"), "under": 0.5, "no_rel": 0.5}, "relations.0.probs.on"),
        ({"on": -0.1, "under": 0.6, "no_rel": 0.5}, "relations.0.probs.on"),
        ({"on": 0.5, "under": 0.5, "no_rel": 0.5}, "relations.0.probs"),
        ({"on": 0.5, "under": 0.5}, "relations.0.probs.no_rel"),
    ],
)
def test_bad_probabilities_raise_scene_error_naming_the_field(probs, field):
    """NaN, negative, missing or badly summing probabilities name the field."""
    with pytest.raises(SceneError, match=rf"^{field}"):
        Scene(objects=THREE, relations=[{"subject": "box", "object": "tape", "probs": probs}])


def test_probabilities_within_tolerance_are_renormalised():
    """A sum within 0.01 of 1 is accepted and renormalised to 1."""
    p = RelationProbs(on=0.6, under=0.3, no_rel=0.105)
    assert p.on + p.under + p.no_rel == pytest.approx(1.0, abs=1e-15)
    assert p.on == pytest.approx(0.6 / 1.005)


def test_relation_needs_exactly_one_of_kind_and_probs():
    """Neither or both of kind/probs is a validation error; confidence goes with kind."""
    with pytest.raises(ValidationError, match="exactly one of kind or probs"):
        Relation(subject="a", object="b")
    with pytest.raises(ValidationError, match="exactly one of kind or probs"):
        Relation(subject="a", object="b", kind="on", probs={"on": 1, "under": 0, "no_rel": 0})
    with pytest.raises(ValidationError, match="confidence goes with kind"):
        Relation(subject="a", object="b", confidence=0.5, probs={"on": 1, "under": 0, "no_rel": 0})
    assert Relation(subject="a", object="b", kind="under").confidence == 1.0


@pytest.mark.parametrize("confidence", [0.0, 1.5, float("nan")])
def test_bad_confidence_is_rejected(confidence):
    """Confidence must be in (0, 1]."""
    with pytest.raises(ValidationError, match="confidence"):
        Relation(subject="a", object="b", kind="on", confidence=confidence)


def test_bad_kind_is_rejected():
    """kind is one of on, under, no_rel."""
    with pytest.raises(SceneError, match="relations.0.kind"):
        Scene(objects=THREE, relations=[{"subject": "box", "object": "tape", "kind": "above"}])


@pytest.mark.parametrize(
    "obj",
    [
        {"id": "a", "label": "x", "bbox": (10, 0, 5, 5)},
        {"id": "a", "label": "x", "bbox": (0, 0, 5)},
        {"id": "a", "label": "x", "score": 1.2},
        {"id": "", "label": "x"},
        {"id": "a", "label": "x", "color": "red"},
        {"id": "a", "label": "x", "grasps": [{"x": 0, "y": 0, "w": 1, "h": 1, "theta": -90}]},
    ],
)
def test_bad_objects_are_rejected(obj):
    """Bad boxes, scores, empty ids, extra fields and grasp angles raise SceneError."""
    with pytest.raises(SceneError, match=r"^objects\.0"):
        Scene(objects=[obj])


def test_models_are_frozen_and_hold_tuples():
    """Models are frozen; sequences inside are tuples."""
    obj = SceneObject(id="a", label="x", grasps=[Grasp(x=1, y=2, w=3, h=4, theta=90)])
    assert isinstance(obj.grasps, tuple)
    with pytest.raises(ValidationError):
        obj.label = "y"  # type: ignore[misc]


def test_get_ids_and_unknown_get():
    """ids keeps scene order; get finds by id; an unknown id lists ids and labels."""
    scene = Scene(objects=[{"id": "t2", "label": "tape"}, {"id": "b1", "label": "box"}])
    assert scene.ids == ("t2", "b1")
    assert scene.get("b1").label == "box"
    with pytest.raises(TargetNotFoundError, match="labels present: box, tape") as err:
        scene.get("x")
    assert isinstance(err.value, LookupError)


def test_remove_drops_objects_and_their_relations():
    """remove returns a new scene without the objects and every relation naming them."""
    scene = Scene.model_validate_json(EXAMPLE.read_text())
    left = scene.remove("box")
    assert left.ids == ("toothpaste", "tape")
    assert all("box" not in (r.subject, r.object) for r in left.relations)
    assert len(left.relations) == 1 and scene.ids == ("box", "toothpaste", "tape")
    assert left == Scene.model_validate(left.model_dump())
    with pytest.raises(TargetNotFoundError, match="'nope'"):
        scene.remove("nope")


@given(st.one_of(consistent_scenes(max_objects=6), noisy_scenes(max_objects=6)))
def test_json_round_trip(scene):
    """A scene survives model_dump_json / model_validate_json unchanged."""
    again = Scene.model_validate_json(scene.model_dump_json())
    assert again == scene
    np.testing.assert_array_equal(again.to_matrix(), scene.to_matrix())


def test_mapping_validation_errors_are_scene_errors():
    """model_validate and model_validate_json raise SceneError too."""
    with pytest.raises(SceneError, match="objects"):
        Scene.model_validate({"relations": []})
    with pytest.raises(SceneError):
        Scene.model_validate_json("{not json")


@pytest.mark.parametrize(("n", "seed"), [(1, 0), (2, 1), (5, 2), (12, 3)])
def test_from_matrix_round_trips_through_to_matrix(n, seed):
    """from_matrix(m).to_matrix() equals m with both orders averaged."""
    m = _pile_matrix(n, seed)
    scene = Scene.from_matrix([f"l{k}" for k in range(n)], m)
    np.testing.assert_allclose(scene.to_matrix(), _averaged(m), atol=1e-12)
    again = Scene.model_validate_json(scene.model_dump_json())
    np.testing.assert_allclose(again.to_matrix(), _averaged(m), atol=1e-12)


def test_from_matrix_builds_one_relation_per_uncertain_pair():
    """One probs relation per pair i < j, none for pairs that are certainly unrelated."""
    m = np.zeros((3, 3, 3))
    m[:, :, 2] = 1.0
    m[0, 2] = (0.7, 0.1, 0.2)
    m[2, 0] = (0.0, 0.0, 1.0)
    scene = Scene.from_matrix(["a", "b", "c"], m, ids=["x", "y", "z"])
    assert [(r.subject, r.object) for r in scene.relations] == [("x", "z")]
    assert scene.relations[0].probs == RelationProbs(on=0.35, under=0.05, no_rel=0.6)
    assert scene.relations[0].kind is None and scene.relations[0].confidence is None


def test_from_matrix_defaults_and_extras():
    """Default ids are "0".."N-1"; scores, boxes and grasps land on the objects."""
    m = np.zeros((2, 2, 3))
    m[:, :, 2] = 1.0
    g = Grasp(x=5, y=5, w=4, h=2, theta=10)
    scene = Scene.from_matrix(
        ["cup", "box"], m, scores=[0.9, 0.8], boxes=[[0, 0, 10, 10], [1, 1, 5, 5]], grasps=[[g], []]
    )
    assert scene.ids == ("0", "1")
    assert scene.get("0").score == 0.9 and scene.get("1").bbox == (1, 1, 5, 5)
    assert scene.get("0").grasps == (g,) and scene.get("1").grasps == ()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"probs": np.zeros((2, 2))}, r"probs: shape \(2, 2\), expected \(2, 2, 3\)"),
        ({"probs": "abc"}, "probs: "),
        ({"ids": ["a", "a"]}, r"ids\[1\] \('a'\): duplicate id, also ids\[0\]"),
        ({"ids": ["a"]}, "ids: 1 ids, expected 2"),
        ({"scores": [0.5]}, r"scores: shape \(1,\), expected \(2,\)"),
        ({"scores": [0.5, 2.0]}, r"object #1 \('1'\): score"),
        ({"boxes": [[0, 0, 1, 1], [5, 5, 1, 1]]}, r"object #1 \('1'\): bbox"),
        ({"grasps": [[]]}, "grasps: 1 entries, expected 2"),
    ],
)
def test_from_matrix_bad_input_names_the_entry(kwargs, message):
    """Bad shapes, ids, scores, boxes and grasps raise SceneError naming the entry."""
    m = np.zeros((2, 2, 3))
    m[:, :, 2] = 1.0
    args = {"probs": m, **kwargs}
    with pytest.raises(SceneError, match=message):
        Scene.from_matrix(["a", "b"], args.pop("probs"), **args)


@pytest.mark.parametrize("bad", [(np.nan, 0.5, 0.5), (-0.2, 0.6, 0.6), (0.5, 0.5, 0.5)])
def test_from_matrix_bad_probabilities_name_the_pair(bad):
    """NaN, negative or badly summing entries name probs[i, j]."""
    m = np.zeros((3, 3, 3))
    m[:, :, 2] = 1.0
    m[2, 1] = bad
    with pytest.raises(SceneError, match=r"probs\[2, 1\]"):
        Scene.from_matrix(["a", "b", "c"], m)


def test_from_matrix_ignores_the_diagonal():
    """The diagonal may hold anything; it is not an entry of a pair."""
    m = np.zeros((2, 2, 3))
    m[:, :, 2] = 1.0
    m[0, 0] = (np.nan, 5.0, -1.0)
    assert Scene.from_matrix(["a", "b"], m).relations == ()


def test_to_matrix_follows_scene_order():
    """to_matrix is in scene.objects order, not id order."""
    scene = Scene.model_validate(json.loads(EXAMPLE.read_text()))
    m = scene.to_matrix()
    assert m[0, 1].tolist() == pytest.approx([0.86, 0.04, 0.10])  # box, toothpaste
    assert m[2, 1].tolist() == pytest.approx([0.07, 0.81, 0.12])  # tape, toothpaste


# -- hardening: every valid scene round-trips, every bad document is a SceneError -------------

#: Characters an id or label may hold: anything but control characters, line breaks, surrogates.
_PRINTABLE = st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp"))
_FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
_UNIT = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def _off_by_a_little(draw: st.DrawFn) -> dict[str, float]:
    """Three probabilities whose sum is within 0.01 of 1, so validation renormalises them."""
    on, under = draw(_UNIT), draw(_UNIT)
    on, under = on / 2, under / 2
    no_rel = draw(st.floats(max(0.0, 1 - on - under - 0.0099), min(1.0, 1 - on - under + 0.0099)))
    return {"on": on, "under": under, "no_rel": no_rel}


@st.composite
def valid_scene_documents(draw: st.DrawFn, *, max_objects: int = 5) -> dict:
    """A valid Scene mapping with odd but legal ids, labels, boxes, grasps and renormalised probs."""
    ids = draw(
        st.lists(st.text(_PRINTABLE, min_size=1, max_size=6), max_size=max_objects, unique=True)
    )
    objects = []
    for object_id in ids:
        obj = {
            "id": object_id,
            "label": draw(st.text(_PRINTABLE, max_size=6)),
            "score": draw(_UNIT),
        }
        if draw(st.booleans()):
            x1, y1 = draw(_FINITE), draw(_FINITE)
            x2, y2 = draw(_FINITE), draw(_FINITE)
            if x1 < x2 and y1 < y2:
                obj["bbox"] = [x1, y1, x2, y2]
        obj["grasps"] = [
            {
                "x": draw(_FINITE),
                "y": draw(_FINITE),
                "w": draw(st.floats(0, 1e300)),
                "h": draw(st.floats(0, 1e300)),
                "theta": draw(st.floats(-89.999, 90.0)),
                "score": draw(_UNIT),
            }
            for _ in range(draw(st.integers(0, 2)))
        ]
        objects.append(obj)
    relations = []
    if len(ids) >= 2:
        for _ in range(draw(st.integers(0, 6))):
            a, b = draw(st.permutations(ids))[:2]
            if draw(st.booleans()):
                relations.append(
                    {
                        "subject": a,
                        "object": b,
                        "kind": draw(st.sampled_from(["on", "under", "no_rel"])),
                        "confidence": draw(st.floats(1e-300, 1.0)),
                    }
                )
            else:
                relations.append({"subject": a, "object": b, "probs": draw(_off_by_a_little())})
    return {"objects": objects, "relations": relations}


@settings(max_examples=300)
@given(
    st.one_of(
        valid_scene_documents(), consistent_scenes(max_objects=6), noisy_scenes(max_objects=6)
    )
)
def test_every_valid_scene_round_trips_through_json(document):
    """model_validate_json(model_dump_json()) gives an equal Scene, renormalised probabilities too."""
    scene = document if isinstance(document, Scene) else Scene.model_validate(document)
    again = Scene.model_validate_json(scene.model_dump_json())
    assert again == scene
    assert Scene.model_validate_json(again.model_dump_json()) == again
    assert np.array_equal(again.to_matrix(), scene.to_matrix())


def test_renormalised_probabilities_are_a_fixed_point():
    """Validating renormalised probabilities again leaves them bit for bit as they are."""
    probs = RelationProbs(on=0.1, under=0.2, no_rel=0.695)
    assert RelationProbs.model_validate_json(probs.model_dump_json()) == probs
    assert RelationProbs(**probs.model_dump()) == probs


@pytest.mark.parametrize(
    "bad",
    [
        "a\nb",
        "a\rb",
        "tab\there",
        "nul\x00",
        "esc\x1b[2J",
        "del\x7f",
        "c1\x85",
        "ls\u2028",
        "ps\u2029",
    ],
)
@pytest.mark.parametrize("field", ["id", "label"])
def test_ids_and_labels_refuse_control_characters(bad, field):
    """A control character or line break in an id or label is a SceneError naming the field."""
    obj = {"id": "a", "label": "a", field: bad}
    with pytest.raises(SceneError, match=rf"objects\.0\.{field}: .*control character") as info:
        Scene(objects=[obj])
    assert "\n" not in str(info.value)
    with pytest.raises(SceneError, match="control character"):
        Scene.from_matrix(
            ["ok"] if field == "id" else [bad],
            np.array([[[0, 0, 1.0]]]),
            ids=[bad] if field == "id" else None,
        )


def test_lone_surrogates_are_refused():
    """A lone surrogate (not encodable as UTF-8) in an id or label is a SceneError."""
    for field in ("id", "label"):
        with pytest.raises(SceneError, match=rf"objects\.0\.{field}: "):
            Scene(objects=[{"id": "a", "label": "a", field: "x\ud800"}])


def test_ids_may_hold_spaces_punctuation_and_any_script():
    """Spaces, quotes, brackets, accents, CJK and emoji are fine in ids and labels."""
    ids = ["mobile phone", 'o\'brien "x"', "[a] {b}", "café", "テープ", "🍎"]
    scene = Scene(objects=[{"id": i, "label": i} for i in ids])
    assert scene.ids == tuple(ids)


def _mutations(document: dict) -> st.SearchStrategy[str]:
    """Ways to break a valid document: a leaf replaced, a key dropped or added, text cut short."""
    junk = st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
        lambda inner: (
            st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3)
        ),
        max_leaves=6,
    )

    def paths(node, prefix=()):
        yield prefix
        if isinstance(node, dict):
            for k, v in node.items():
                yield from paths(v, (*prefix, k))
        elif isinstance(node, list):
            for k, v in enumerate(node):
                yield from paths(v, (*prefix, k))

    every = list(paths(document))

    @st.composite
    def mutate(draw: st.DrawFn) -> str:
        doc = json.loads(json.dumps(document))
        path = draw(st.sampled_from(every))
        how = draw(st.sampled_from(["replace", "drop", "add", "cut", "deep", "big"]))
        text = json.dumps(doc)
        if how == "cut":
            return text[: draw(st.integers(0, max(0, len(text) - 1)))]
        if how == "deep":
            depth = draw(st.integers(150, 3000))
            return text[:-1] + ', "x": ' + "[" * depth + "]" * depth + "}"
        if how == "big":
            return text[:-1] + ', "x": ' + "9" * draw(st.integers(4301, 4400)) + "}"
        if not path:
            return json.dumps(draw(junk))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if how == "replace":
            parent[path[-1]] = draw(junk)
        elif how == "drop" and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(max_size=4))] = draw(junk)
        return json.dumps(doc, allow_nan=True)

    return mutate()


_DOCUMENTS = st.one_of(
    valid_scene_documents(max_objects=3).map(json.dumps),
    valid_scene_documents(max_objects=3).flatmap(_mutations),
    st.text(max_size=40),
    st.binary(max_size=40),
)


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ('{"objects": [], "relations": [], "\\n": null}', "'\\n': Extra inputs"),
        ('{"objects": [], "a\\u001bb": 1}', "'a\\x1bb': Extra inputs"),
        ('{"objects": [{"id": "a", "label": "a", "x\\ny": 1}]}', "objects.0.'x\\ny': Extra"),
        ('{"objects": [], "": 1}', "'': Extra inputs"),
    ],
)
def test_unknown_key_with_a_control_character_is_named_on_one_line(text, named):
    """An unknown key holding a newline or an escape (or empty) is quoted in the one-line error."""
    with pytest.raises(SceneError) as info:
        Scene.model_validate_json(text)
    assert str(info.value).startswith(named) and str(info.value).isprintable()


@settings(max_examples=2000)
@given(_DOCUMENTS)
def test_fuzz_scene_documents_end_in_a_scene_or_a_scene_error(text):
    """Any document, valid or not, gives a Scene or a one-line SceneError, in the API and the CLI."""
    from relgraph.cli import main

    try:
        scene = Scene.model_validate_json(text)
    except SceneError as err:
        assert "\n" not in str(err)
        scene = None
    if isinstance(text, bytes):
        return
    err = io.StringIO()
    with (
        mock.patch.object(sys, "stdin", io.StringIO(text)),
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(err),
    ):
        status = main(["plan", "-"])
    assert status in (0, 2), err.getvalue()
    assert (status == 0) == (scene is not None), (text[:200], err.getvalue())
    if status == 2:
        assert err.getvalue().count("\n") == 1 and err.getvalue().startswith(
            "relgraph: error: <stdin>: "
        )
