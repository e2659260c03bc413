"""Typed scene graphs: objects, their grasps, and relation records between pairs of objects.

Pydantic validates at this edge; :class:`Scene` also carries the numpy :class:`PairTable` the core uses.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from relgraph._errors import SceneError, TargetNotFoundError
from relgraph._probability import NONE, PairTable, build_table, kind_triple
from relgraph._types import (
    Angle,
    Confidence,
    FiniteFloat,
    Label,
    NonNegativeFloat,
    ObjectId,
    Probability,
    RelationKind,
)

__all__ = ["Grasp", "Mask", "Relation", "RelationProbs", "Scene", "SceneObject", "as_scene"]

_FROZEN = ConfigDict(frozen=True, extra="forbid")
#: A probs record may sum to 1 within this tolerance; it is then renormalised.
SUM_TOLERANCE = 0.01
#: A sum this close to 1 is left as it is: renormalising it again could move a value by an ulp,
#: so ``model_validate_json(model_dump_json())`` would not give the same probabilities back.
EXACT_SUM = 1e-12
#: from_matrix keeps a pair unless its averaged P(none) is at least 1 - this.
CERTAIN_NONE = 1e-9


def _construct(cls: type[BaseModel], fields: dict[str, Any]) -> Any:
    """Build an already-validated model without validation (internal hot paths only)."""
    obj = cls.__new__(cls)
    object.__setattr__(obj, "__dict__", fields)
    object.__setattr__(obj, "__pydantic_fields_set__", set(fields))
    object.__setattr__(obj, "__pydantic_extra__", None)
    object.__setattr__(obj, "__pydantic_private__", None)
    return obj


def _id_list(ids: Iterable[str], limit: int = 20) -> str:
    """Return the sorted ids as ``a, b, c`` (shortened past ``limit``)."""
    ordered = sorted(ids)
    text = ", ".join(ordered[:limit])
    if len(ordered) > limit:
        text += f", ... ({len(ordered) - limit} more)"
    return text


def _scene_error(err: ValidationError) -> SceneError:
    """Turn pydantic's error into a one-line SceneError naming the field."""
    first = err.errors()[0]
    # A key is user text: one with a newline or an escape (or an empty one) is shown quoted, so
    # the message stays one line that names it.
    loc = ".".join(
        str(part) if str(part).isprintable() and str(part) else repr(str(part))
        for part in first["loc"]
    )
    msg = first["msg"].removeprefix("Value error, ")
    text = f"{loc}: {msg}" if loc else msg
    if err.error_count() > 1:
        text += f" (and {err.error_count() - 1} more errors)"
    return SceneError(text)


class Grasp(BaseModel):
    """An oriented grasp rectangle; with its object's label it is the 6-D grasp {x, y, w, h, θ, cls}.

    Parameters
    ----------
    x, y : float
        Centre in pixels.
    w, h : float
        Width (gripper opening) and height in pixels, >= 0.
    theta : float
        Angle in degrees, in (-90, 90].
    score : float
        Confidence in [0, 1] (default 1).

    Examples
    --------
    >>> Grasp(x=10, y=20, w=30, h=8, theta=45).score
    1.0
    """

    model_config = _FROZEN

    x: FiniteFloat
    y: FiniteFloat
    w: NonNegativeFloat
    h: NonNegativeFloat
    theta: Angle
    score: Probability = 1.0


class Mask(BaseModel):
    """A binary image mask as COCO's uncompressed run-length encoding (RLE).

    ``counts`` are the lengths of alternating runs of 0 and 1 over the pixels in column-major
    order (down the first column, then the next), starting with a run of 0 (possibly empty):
    the layout of ``pycocotools.mask``, so ``pycocotools.mask.frPyObjects(m.model_dump(), h,
    w)`` reads it too. :meth:`from_array` and :meth:`to_array` convert with numpy.

    Parameters
    ----------
    size : (int, int)
        (height, width) of the image.
    counts : tuple of int
        Run lengths, each >= 0, summing to height * width.

    Examples
    --------
    >>> m = Mask.from_array(np.array([[0, 1, 1], [0, 1, 0]], bool))
    >>> m.size, m.counts
    ((2, 3), (2, 3, 1))
    >>> m.to_array().astype(int).tolist()
    [[0, 1, 1], [0, 1, 0]]
    >>> m.area
    3
    """

    model_config = _FROZEN

    size: tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]]
    counts: tuple[Annotated[int, Field(ge=0)], ...]

    @model_validator(mode="after")
    def _check_counts(self) -> Mask:
        h, w = self.size
        if sum(self.counts) != h * w:
            raise ValueError(f"mask counts sum to {sum(self.counts)}, not height * width = {h * w}")
        return self

    @classmethod
    def from_array(cls, mask: Any) -> Mask:
        """Encode a 2-D array (nonzero = in the mask) as run lengths.

        Raises
        ------
        SceneError
            If ``mask`` is not 2-D.
        """
        array = np.asarray(mask)
        if array.ndim != 2:
            raise SceneError(f"mask: expected a 2-D array, got shape {array.shape}")
        flat = (array != 0).ravel(order="F").astype(np.int8)
        # where the value changes, with a leading 0 so that the first run counts zeros
        edges = np.flatnonzero(
            np.diff(np.concatenate([[0], flat, [1 - flat[-1] if flat.size else 1]]))
        )
        counts = np.diff(np.concatenate([[0], edges]))
        return _construct(
            cls,
            {"size": (int(array.shape[0]), int(array.shape[1])), "counts": tuple(counts.tolist())},
        )

    def to_array(self) -> np.ndarray:
        """The mask as a bool array of shape ``size``."""
        h, w = self.size
        values = np.arange(len(self.counts)) % 2 == 1
        flat = np.repeat(values, self.counts)
        return flat.reshape((h, w), order="F")

    @property
    def area(self) -> int:
        """Pixels in the mask."""
        return int(sum(self.counts[1::2]))


class SceneObject(BaseModel):
    """A perceived object.

    Parameters
    ----------
    id : str
        Unique in its scene.
    label : str
        The class name (several objects may share it).
    score : float
        Detection confidence in [0, 1] (default 1).
    bbox : (x1, y1, x2, y2) or None
        Pixel box with x1 < x2 and y1 < y2.
    grasps : tuple of Grasp
        Default empty.
    mask : Mask or None
        The object's visible pixels in the image (default None; left out of the JSON then).

    Examples
    --------
    >>> SceneObject(id="tape", label="tape", bbox=(0, 0, 10, 5)).bbox
    (0.0, 0.0, 10.0, 5.0)
    """

    model_config = _FROZEN

    id: ObjectId
    label: Label
    score: Probability = 1.0
    bbox: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    grasps: tuple[Grasp, ...] = ()
    mask: Mask | None = Field(default=None, exclude_if=lambda value: value is None)

    def __repr_args__(self) -> Any:
        # without a mask the repr stays as it was before masks existed
        return [(k, v) for k, v in super().__repr_args__() if not (k == "mask" and v is None)]

    @model_validator(mode="after")
    def _check_bbox(self) -> SceneObject:
        if self.bbox is not None:
            x1, y1, x2, y2 = self.bbox
            if not (x1 < x2 and y1 < y2):
                raise ValueError(f"bbox {self.bbox} of {self.id!r} needs x1 < x2 and y1 < y2")
        return self


class RelationProbs(BaseModel):
    """Probabilities of the three states of an ordered pair (subject, object).

    ``on`` = P(subject on object), ``under`` = P(object on subject), ``no_rel`` = P(none). Each is
    in [0, 1]; they must sum to 1 within 0.01 and are renormalised to sum to 1 (to within
    1e-12; a sum that close is kept as it is, so a JSON round trip returns equal values).

    Examples
    --------
    >>> RelationProbs(on=0.5, under=0.3, no_rel=0.205).on
    0.49751243781094523
    """

    model_config = _FROZEN

    on: Probability
    under: Probability
    no_rel: Probability

    @model_validator(mode="after")
    def _normalise(self) -> RelationProbs:
        total = self.on + self.under + self.no_rel
        if abs(total - 1.0) > SUM_TOLERANCE:
            raise ValueError(
                f"probabilities (on={self.on}, under={self.under}, no_rel={self.no_rel}) "
                f"sum to {total:.6g}, not 1 (within {SUM_TOLERANCE})"
            )
        if abs(total - 1.0) > EXACT_SUM:
            # Frozen model: renormalise in place once, during validation. The result sums to 1
            # within a few ulps, so validating it again (a JSON round trip) leaves it alone.
            object.__setattr__(self, "on", self.on / total)
            object.__setattr__(self, "under", self.under / total)
            object.__setattr__(self, "no_rel", self.no_rel / total)
        return self


class Relation(BaseModel):
    """A record about the ordered pair (subject, object): a ``kind`` or ``probs``, not both.

    "subject on object" means the subject rests on the object (in VMRD terms the object is the
    subject's father); ``under`` is the mirror. With ``kind``, ``confidence`` in (0, 1] defaults
    to 1 and ``probs`` is None; with ``probs``, ``kind`` and ``confidence`` are None.

    Examples
    --------
    >>> Relation(subject="box", object="toothpaste", kind="on").confidence
    1.0
    >>> Relation(subject="box", object="tape", probs={"on": 0.1, "under": 0.0, "no_rel": 0.9}).kind
    """

    model_config = _FROZEN

    subject: ObjectId
    object: ObjectId
    kind: RelationKind | None = None
    confidence: Confidence | None = None
    probs: RelationProbs | None = None

    @model_validator(mode="before")
    @classmethod
    def _default_confidence(cls, data: Any) -> Any:
        if (
            isinstance(data, dict)
            and data.get("kind") is not None
            and data.get("confidence") is None
        ):
            data = {**data, "confidence": 1.0}
        return data

    @model_validator(mode="after")
    def _one_of(self) -> Relation:
        if (self.kind is None) == (self.probs is None):
            raise ValueError(
                f"relation ({self.subject!r}, {self.object!r}) needs exactly one of kind or probs"
            )
        if self.probs is not None and self.confidence is not None:
            raise ValueError(
                f"relation ({self.subject!r}, {self.object!r}): confidence goes with kind, not probs"
            )
        return self

    def triple(self) -> tuple[float, float, float]:
        """Return (on, under, no_rel) of this record for its ordered pair (subject, object)."""
        if self.probs is not None:
            return (self.probs.on, self.probs.under, self.probs.no_rel)
        return kind_triple(self.kind, self.confidence)  # type: ignore[arg-type]

    def describe(self) -> str:
        """Return ``'box' on 'tape'`` (or ``'box', 'tape'`` for a probs record)."""
        if self.kind is not None:
            return f"{self.subject!r} {self.kind} {self.object!r}"
        return f"{self.subject!r}, {self.object!r}"


class Scene(BaseModel):
    """Objects and relation records; the input of every planner.

    Unknown ids, self relations and duplicate object ids raise :class:`SceneError` naming the
    entry (relations are numbered from 0, as in the JSON path ``relations.3``). So does any
    field-level problem, e.g. probabilities that do not sum to 1.

    Examples
    --------
    >>> scene = Scene(
    ...     objects=[{"id": "box", "label": "box"}, {"id": "tape", "label": "tape"}],
    ...     relations=[{"subject": "box", "object": "tape", "kind": "on", "confidence": 0.9}],
    ... )
    >>> scene.ids
    ('box', 'tape')
    >>> Scene(objects=[{"id": "box", "label": "box"}],
    ...       relations=[{"subject": "box", "object": "tpae", "kind": "on"}])
    Traceback (most recent call last):
    ...
    relgraph._errors.SceneError: relation #0 ('box' on 'tpae'): unknown object 'tpae'; objects are box
    """

    model_config = _FROZEN

    objects: tuple[SceneObject, ...]
    relations: tuple[Relation, ...] = ()

    def __init__(self, /, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise _scene_error(err) from err

    @classmethod
    def model_validate(cls, obj: Any, *args: Any, **kwargs: Any) -> Scene:
        """Validate a mapping (or Scene) as a Scene; bad input raises :class:`SceneError`."""
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as err:
            raise _scene_error(err) from err

    @classmethod
    def model_validate_json(cls, json_data: Any, *args: Any, **kwargs: Any) -> Scene:
        """Validate JSON text as a Scene; bad input raises :class:`SceneError`."""
        try:
            return super().model_validate_json(json_data, *args, **kwargs)
        except ValidationError as err:
            raise _scene_error(err) from err

    @model_validator(mode="after")
    def _check_ids(self) -> Scene:
        seen: dict[str, int] = {}
        for k, o in enumerate(self.objects):
            if o.id in seen:
                raise ValueError(f"object #{k} ({o.id!r}): duplicate id, also object #{seen[o.id]}")
            seen[o.id] = k
        for k, r in enumerate(self.relations):
            for end in (r.subject, r.object):
                if end not in seen:
                    raise ValueError(
                        f"relation #{k} ({r.describe()}): unknown object {end!r}; "
                        f"objects are {_id_list(seen)}"
                    )
            if r.subject == r.object:
                raise ValueError(
                    f"relation #{k} ({r.describe()}): an object cannot relate to itself"
                )
        return self

    # -- lookups ---------------------------------------------------------------------------
    @property
    def ids(self) -> tuple[str, ...]:
        """The object ids in scene order."""
        return self._lookup[0]

    @cached_property
    def _lookup(self) -> tuple[tuple[str, ...], dict[str, int]]:
        ids = tuple(o.id for o in self.objects)
        return ids, {i: k for k, i in enumerate(ids)}

    def _missing(self, ident: str) -> TargetNotFoundError:
        labels = sorted({o.label for o in self.objects})
        return TargetNotFoundError(
            f"unknown object {ident!r}; ids are {_id_list(self.ids)}; "
            f"labels present: {', '.join(labels) if labels else '(none)'}"
        )

    def get(self, id: str) -> SceneObject:
        """Return the object with this id.

        Raises
        ------
        TargetNotFoundError
            If no object has this id (the message lists the ids and labels present).

        Examples
        --------
        >>> Scene(objects=[{"id": "t1", "label": "tape"}]).get("t1").label
        'tape'
        """
        k = self._lookup[1].get(id) if isinstance(id, str) else None
        if k is None:
            raise self._missing(id)
        return self.objects[k]

    def remove(self, *ids: str) -> Scene:
        """Return a new Scene without these objects and every relation that names them.

        Raises
        ------
        TargetNotFoundError
            If an id is not in the scene.

        Examples
        --------
        >>> s = Scene(objects=[{"id": "a", "label": "x"}, {"id": "b", "label": "x"}],
        ...           relations=[{"subject": "a", "object": "b", "kind": "on"}])
        >>> s.remove("a")
        Scene(objects=(SceneObject(id='b', label='x', score=1.0, bbox=None, grasps=()),), relations=())
        """
        index = self._lookup[1]
        for i in ids:
            if not isinstance(i, str) or i not in index:
                raise self._missing(i)
        gone = set(ids)
        objects = tuple(o for o in self.objects if o.id not in gone)
        relations = tuple(
            r for r in self.relations if r.subject not in gone and r.object not in gone
        )
        # Valid by construction: a subset of a valid scene.
        return _construct(Scene, {"objects": objects, "relations": relations})

    # -- matrices --------------------------------------------------------------------------
    @cached_property
    def _table(self) -> PairTable:
        index = self._lookup[1]
        rels = self.relations
        subject = np.fromiter([index[r.subject] for r in rels], np.int64, len(rels))
        obj = np.fromiter([index[r.object] for r in rels], np.int64, len(rels))
        rows = []
        for r in rels:
            p = r.probs
            if p is not None:
                rows.append((p.on, p.under, p.no_rel))
            else:
                rows.append(kind_triple(r.kind, r.confidence))  # type: ignore[arg-type]
        triples = np.array(rows, dtype=np.float64).reshape(-1, 3)
        return build_table(self.ids, subject, obj, triples)

    def to_matrix(self) -> np.ndarray:
        """Return the probability model as (on, under, no_rel) of ordered pair (i, j).

        Returns
        -------
        numpy.ndarray of float64, shape [N, N, 3]
            In ``scene.objects`` order: records averaged and mirrored, a pair with no record is
            (0, 0, 1), and so is the diagonal. ``[i, j]`` and ``[j, i]`` are mirrors.

        Examples
        --------
        >>> s = Scene(objects=[{"id": "a", "label": "x"}, {"id": "b", "label": "x"}],
        ...           relations=[{"subject": "b", "object": "a", "kind": "on", "confidence": 0.8}])
        >>> s.to_matrix()[0].round(2).tolist()
        [[0.0, 0.0, 1.0], [0.1, 0.8, 0.1]]
        """
        rank = self._table.rank
        return self._table.dense()[np.ix_(rank, rank)]

    @classmethod
    def from_matrix(
        cls,
        labels: Sequence[str],
        probs: Any,
        *,
        ids: Sequence[str] | None = None,
        scores: Any = None,
        boxes: Any = None,
        grasps: Sequence[Sequence[Grasp]] | None = None,
        masks: Sequence[Mask | None] | None = None,
    ) -> Scene:
        """Build a Scene from a detector's pairwise output.

        Each unordered pair i < j becomes at most one ``probs`` Relation with subject ``ids[i]``
        and object ``ids[j]``: the average of ``probs[i, j]`` and the mirror of ``probs[j, i]``
        (the core averages the two orders anyway, so nothing is lost). Pairs whose averaged
        P(none) is 1 (within 1e-9) get no Relation: a missing pair already means "none" with
        probability 1. So ``Scene.from_matrix(labels, m).to_matrix()`` equals ``m`` with its two
        orders averaged. Only the kept relations are built; the checks run on arrays.

        Parameters
        ----------
        labels : sequence of str, length N
        probs : array-like of float, shape [N, N, 3]
            (on, under, no_rel) of ordered pair (i, j): "i on j", "i under j", none. Off the
            diagonal each entry is in [0, 1] and sums to 1 within 0.01; the diagonal is ignored.
        ids : sequence of str, optional
            Unique ids; default ``"0"``, ``"1"``, ..., ``str(N - 1)``.
        scores : array-like of float, shape [N], optional
            Detection scores in [0, 1] (default 1).
        boxes : array-like of float, shape [N, 4], optional
            (x1, y1, x2, y2) pixel boxes.
        grasps : sequence of N sequences of Grasp, optional
        masks : sequence of N Mask or None, optional
            Each object's visible mask.

        Returns
        -------
        Scene

        Raises
        ------
        SceneError
            On a bad shape, NaN, a value outside [0, 1], a bad sum, or a bad id, score or box;
            the message names the entry.

        Examples
        --------
        >>> m = np.zeros((2, 2, 3)); m[:, :, 2] = 1
        >>> m[0, 1] = (0.9, 0.0, 0.1); m[1, 0] = (0.0, 0.7, 0.3)
        >>> s = Scene.from_matrix(["box", "tape"], m)
        >>> s.relations[0].probs
        RelationProbs(on=0.8, under=0.0, no_rel=0.2)
        >>> s.to_matrix()[1, 0].tolist()
        [0.0, 0.8, 0.2]
        """
        if isinstance(labels, (str, bytes)) or not isinstance(labels, Sequence):
            raise SceneError(f"labels: expected a sequence of str, got {type(labels).__name__}")
        n = len(labels)
        try:
            p = np.asarray(probs, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise SceneError(f"probs: not a numeric array ({err})") from err
        if p.shape != (n, n, 3):
            raise SceneError(f"probs: shape {p.shape}, expected ({n}, {n}, 3) for {n} labels")
        off = ~np.eye(n, dtype=bool)
        entries = p[off]
        bad = ~np.isfinite(entries).all(axis=1)
        bad |= ((entries < 0.0) | (entries > 1.0)).any(axis=1)
        sums = entries.sum(axis=1)
        bad |= np.abs(sums - 1.0) > SUM_TOLERANCE
        if bad.any():
            i, j = np.argwhere(off)[np.flatnonzero(bad)[0]]
            v = p[i, j]
            raise SceneError(
                f"probs[{i}, {j}] = ({v[0]:.6g}, {v[1]:.6g}, {v[2]:.6g}): each must be in [0, 1] "
                f"and they must sum to 1 within {SUM_TOLERANCE}"
            )
        p = p / np.where(off, p.sum(axis=2), 1.0)[:, :, None]
        ii, jj = np.triu_indices(n, k=1)
        fwd, back = p[ii, jj], p[jj, ii]
        avg = np.empty((len(ii), 3))
        avg[:, 0] = (fwd[:, 0] + back[:, 1]) / 2.0
        avg[:, 1] = (fwd[:, 1] + back[:, 0]) / 2.0
        avg[:, 2] = (fwd[:, 2] + back[:, 2]) / 2.0
        keep = avg[:, NONE] < 1.0 - CERTAIN_NONE
        ii, jj, avg = ii[keep], jj[keep], avg[keep]
        avg /= avg.sum(axis=1, keepdims=True)

        ids = [str(k) for k in range(n)] if ids is None else list(ids)
        columns: dict[str, Any] = {"id": ids, "label": list(labels)}
        for name, value, shape in (("scores", scores, (n,)), ("boxes", boxes, (n, 4))):
            if value is not None:
                arr = np.asarray(value, dtype=np.float64)
                if arr.shape != shape:
                    raise SceneError(f"{name}: shape {arr.shape}, expected {shape}")
                columns["score" if name == "scores" else "bbox"] = arr.tolist()
        if grasps is not None:
            if len(grasps) != n:
                raise SceneError(f"grasps: {len(grasps)} entries, expected {n}")
            columns["grasps"] = [tuple(g) for g in grasps]
        if masks is not None:
            if len(masks) != n:
                raise SceneError(f"masks: {len(masks)} entries, expected {n}")
            columns["mask"] = list(masks)
        if len(ids) != n:
            raise SceneError(f"ids: {len(ids)} ids, expected {n}")
        rows = [
            dict(zip(columns, values, strict=True))
            for values in zip(*columns.values(), strict=True)
        ]
        objects_list = []
        for k, row in enumerate(rows):
            try:
                objects_list.append(SceneObject.model_validate(row))
            except ValidationError as err:
                raise SceneError(f"object #{k} ({row['id']!r}): {_scene_error(err)}") from err
        objects = tuple(objects_list)
        seen: dict[str, int] = {}
        for k, i in enumerate(ids):
            if i in seen:
                raise SceneError(f"ids[{k}] ({i!r}): duplicate id, also ids[{seen[i]}]")
            seen[i] = k
        # The matrix checks above validated every kept value: build without re-validating.
        relations = tuple(
            _construct(
                Relation,
                {
                    "subject": ids[i],
                    "object": ids[j],
                    "kind": None,
                    "confidence": None,
                    "probs": _construct(RelationProbs, {"on": on, "under": un, "no_rel": no}),
                },
            )
            for i, j, (on, un, no) in zip(ii.tolist(), jj.tolist(), avg.tolist(), strict=True)
        )
        scene: Scene = _construct(cls, {"objects": objects, "relations": relations})
        scene.__dict__["_table"] = build_table(ids, ii, jj, avg)
        return scene


def as_scene(scene: Scene | Mapping[str, Any]) -> Scene:
    """Return ``scene``, a mapping validated as a :class:`Scene`; anything else is a SceneError.

    Examples
    --------
    >>> as_scene({"objects": [{"id": "a", "label": "cup"}]}).ids
    ('a',)
    >>> as_scene(["a"])
    Traceback (most recent call last):
    ...
    relgraph._errors.SceneError: expected a Scene or a mapping, got list
    """
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping):
        return Scene.model_validate(scene)
    raise SceneError(f"expected a Scene or a mapping, got {type(scene).__name__}")
