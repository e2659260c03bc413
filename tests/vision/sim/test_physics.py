"""Tests of relgraph_vision.sim.physics: hand-built stacks, truth, picks, determinism, export."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pybullet")

import relgraph  # noqa: E402
from relgraph_vision.sim import (  # noqa: E402
    PhysicsWorld,
    PickResult,
    Placement,
    World,
    generate_dataset,
    generate_physics,
)
from relgraph_vision.sim._bodies import BODIES, SIZE_RANGES, make_body  # noqa: E402
from relgraph_vision.sim._truth import acyclic, grasp_target  # noqa: E402

SIZE = 96


def _stack(**kw) -> PhysicsWorld:
    """A small box lying on a large one."""
    return PhysicsWorld.from_placements(
        [Placement("box", size=1.0), Placement("box", size=0.0)], size=SIZE, **kw
    )


def _by_id(scene: relgraph.Scene, oid: str) -> relgraph.SceneObject:
    return next(o for o in scene.objects if o.id == oid)


def test_box_on_box_has_exactly_one_on():
    """Two boxes stacked by hand give exactly one relation: the top box on the bottom one."""
    with _stack() as world:
        scene = world.truth()
        assert [(r.subject, r.object, r.kind) for r in scene.relations] == [("2", "1", "on")]
        assert [o.label for o in scene.objects] == ["box", "box"]
        assert all(o.bbox is not None and o.grasps for o in scene.objects)


def test_side_by_side_boxes_have_no_relation():
    """Two boxes apart on the table are not on each other."""
    with PhysicsWorld.from_placements(
        [Placement("box", x=-0.1), Placement("box", x=0.1)], size=SIZE
    ) as world:
        assert world.truth().relations == ()


def test_removing_the_bottom_disturbs_the_top():
    """Picking the lower box lifts the upper one with it: it is disturbed (a collapse), and
    carried out of view it leaves the world."""
    with _stack() as world:
        result = world.pick(_by_id(world.truth(), "1"))
        assert result.picked == "1"
        assert result.disturbed == ("2",) and result.collapse
        assert result.moved["2"][0] > 0.1
        assert [o.id for o in world.truth().objects] in ([], ["2"])


def test_removing_the_top_disturbs_nothing():
    """Picking the upper box leaves the lower one where it was."""
    with _stack() as world:
        result = world.pick(_by_id(world.truth(), "2"))
        assert result == PickResult(picked="2", disturbed=(), moved=result.moved)
        assert set(result.moved) == {"1"} and result.moved["1"][0] < 0.001
        assert world.truth().relations == ()


def test_pick_on_background_fails():
    """A detection whose grasp lies over the table takes nothing and moves nothing."""
    with _stack() as world:
        before = world.observe()
        corner = relgraph.SceneObject(
            id="d0",
            label="box",
            bbox=(0, 0, 3, 3),
            grasps=(relgraph.Grasp(x=1, y=1, w=3, h=2, theta=0),),
        )
        result = world.pick(corner)
        assert result.failed and not result.collapse
        assert result.moved == {"1": (0.0, 0.0), "2": (0.0, 0.0)}
        assert np.array_equal(world.observe(), before)
        nothing = relgraph.SceneObject(id="d1", label="box")
        assert world.pick(nothing).failed


def test_pick_by_box_takes_the_best_covering_body():
    """A detection without grasps takes the body whose visible mask fills most of its box."""
    with _stack() as world:
        top = _by_id(world.truth(), "2")
        result = world.pick(relgraph.SceneObject(id="d", label="box", bbox=top.bbox))
        assert result.picked == "2"


def test_grasp_through_a_hole_takes_the_ring():
    """A grasp centred on a hole takes the body met on both sides along the closing line."""
    seg = np.full((9, 9), -1)
    seg[4, 1] = seg[4, 7] = 5
    assert grasp_target(seg, [4, 4, 8, 2, 0], frozenset({5})) == 5
    seg[4, 7] = 6
    assert grasp_target(seg, [4, 4, 8, 2, 0], frozenset({5, 6})) is None


def test_it_is_a_world(check_world):
    """PhysicsWorld keeps the World contract (observe, truth and pick, by behaviour)."""
    with PhysicsWorld(4, n_objects=3, size=SIZE) as world:
        check_world(world)


def test_world_protocol_and_shapes():
    """PhysicsWorld is a World; observe gives uint8 (H, W, 3) at a (height, width) size."""
    with PhysicsWorld(1, n_objects=2, size=(64, 96)) as world:
        assert isinstance(world, World)
        image = world.observe()
        assert image.dtype == np.uint8 and image.shape == (64, 96, 3)
        scene = world.truth()
        for o in scene.objects:
            x1, y1, x2, y2 = o.bbox
            assert 0 <= x1 < x2 <= 95 and 0 <= y1 < y2 <= 63
        assert world.labels == {o.id: o.label for o in scene.objects}


def test_same_seed_same_world():
    """The same seed and index give the same truth and an identical image, also after a pick."""
    a, b = PhysicsWorld(3, 1, size=SIZE), PhysicsWorld(3, 1, size=SIZE)
    with a, b:
        assert np.array_equal(a.observe(), b.observe())
        assert a.truth() == b.truth()
        ra, rb = a.pick(a.truth().objects[-1]), b.pick(b.truth().objects[-1])
        assert ra == rb
        assert np.array_equal(a.observe(), b.observe()) and a.truth() == b.truth()
        c = PhysicsWorld(3, 2, size=SIZE)
        with c:
            assert not np.array_equal(a.observe(), c.observe())


@pytest.mark.parametrize("mode", ["stack", "pile"])
def test_under_holds_by_truth(mode):
    """With ``under``, that class is unique and the truth has something on it."""
    for index in range(2):
        with PhysicsWorld(7, index, mode=mode, under="tape", size=SIZE) as world:
            scene = world.truth()
            tapes = [o.id for o in scene.objects if o.label == "tape"]
            assert len(tapes) == 1
            assert any(r.object == tapes[0] and r.kind == "on" for r in scene.relations)


def test_generated_objects_are_visible():
    """No object of a generated pile is hidden beyond MAX_OCCLUSION; all have boxes and grasps."""
    from relgraph_vision.datasets.synthetic import MAX_OCCLUSION

    with PhysicsWorld(11, n_objects=5, mode="pile", size=SIZE) as world:
        scene = world.truth()
        assert 2 <= len(scene.objects) <= 5
        assert all(o.bbox is not None and o.grasps for o in scene.objects)
        assert all(occ <= MAX_OCCLUSION for occ, _ in world._occlusion.values())


def test_bad_arguments_name_the_argument():
    """Bad constructor arguments raise ValueError naming what was wrong."""
    for kwargs, word in (
        ({"n_objects": 1}, "n_objects"),
        ({"n_objects": 16}, "n_objects"),
        ({"mode": "heap"}, "mode"),
        ({"under": "tpae"}, "tpae"),
        ({"size": 10}, "size"),
        ({"at_rest": 1}, "at_rest"),
    ):
        with pytest.raises(ValueError, match=word):
            PhysicsWorld(0, **kwargs)
    with pytest.raises(ValueError, match="seed"):
        PhysicsWorld(-1)
    with pytest.raises(ValueError, match="unknown class"):
        PhysicsWorld.from_placements([Placement("sofa")])


def test_a_dataset_world_keeps_a_pile_that_creeps():
    """at_rest=False (the datasets') keeps a dropped pile that creeps within 3 s with nothing
    lifted; the default world, built for picks, redraws it and stays at rest."""
    from relgraph_vision.sim import _pile

    with PhysicsWorld(1, 3, mode="pile", size=64, at_rest=False) as loose:
        assert not _pile.unloads_cleanly(loose, [], at_rest=True)
        assert _pile.unloads_cleanly(loose, [], at_rest=False)
    with PhysicsWorld(1, 3, mode="pile", size=64) as strict:
        assert _pile.unloads_cleanly(strict, [], at_rest=True)


def test_every_class_builds_within_its_size_range():
    """Each of the 15 classes builds a body whose extent lies within its class range."""
    from relgraph_vision.datasets.synthetic import SYNTHETIC_CLASSES
    from relgraph_vision.sim._bodies import body_mesh

    assert BODIES == SYNTHETIC_CLASSES
    rng = np.random.default_rng(0)
    for label in BODIES:
        for t in (0.0, 1.0):
            verts = body_mesh(make_body(rng, label, t))[0]
            extent = np.ptp(verts, axis=0)
            small, large = SIZE_RANGES[label]
            # Handles and caps may stick out a little beyond the nominal length and width.
            assert max(extent) <= max(large) * 1.35 + 0.01, (label, extent)
            assert max(extent) >= max(small) * 0.9, (label, extent)


@pytest.mark.slow
def test_importing_sim_does_not_import_pybullet():
    """``import relgraph_vision.sim`` leaves pybullet unloaded until a world is built."""
    code = "import sys, relgraph_vision.sim; assert 'pybullet' not in sys.modules"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="module")
def physics_dataset(tmp_path_factory):
    """Four physics scenes as ``synth --world physics`` writes them."""
    root = tmp_path_factory.mktemp("physics") / "d"
    return generate_dataset("physics", root, 4, 2, size=SIZE, progress=False)


def test_vmrd_round_trip_of_physics_scenes(physics_dataset):
    """What synth --world physics writes, VMRD reads back as the world's truth, noise-free."""
    import json

    from relgraph_vision.datasets import VMRD
    from relgraph_vision.sim.physics import PHYSICS_VERSION, physics_scene

    data = VMRD(physics_dataset, split="all")
    assert len(data) == 4 and not any(v for k, v in data.noise.items() if k != "images")
    for i in range(4):
        _, record = physics_scene(2, i, SIZE)
        assert data.scene(i) == record.to_scene()
    with PhysicsWorld(2, 0, mode="stack", size=SIZE, at_rest=False) as world:
        assert data.scene(0) == world.truth()
    meta = json.loads((physics_dataset / "synthetic.json").read_text())
    assert meta["world"] == "physics" and meta["generator_version"] == PHYSICS_VERSION
    assert meta["trainval"] + meta["test"] == 4 and meta["at_rest"] is False


def test_synth_at_rest_writes_the_task_worlds_piles(tmp_path, capsys):
    """`synth --world physics --at-rest` keeps the 3-s at-rest trial: its scene 3 of seed 1 is
    the pile a task world builds (1.1's), not the creeping one a plain dataset keeps; the
    flat world refuses the option in one line."""
    import json

    from relgraph_vision.cli import main
    from relgraph_vision.datasets import VMRD

    out = tmp_path / "d"
    argv = ["synth", "--world", "physics", "--n", "4", "--seed", "1", "--size", "64"]
    assert main([*argv, "--out", str(out), "--at-rest", "--no-progress"]) == 0
    assert json.loads((out / "synthetic.json").read_text())["at_rest"] is True
    scene = VMRD(out, split="all").scene(3)
    with PhysicsWorld(1, 3, mode="pile", size=64) as strict:
        assert scene == strict.truth()
    with PhysicsWorld(1, 3, mode="pile", size=64, at_rest=False) as loose:
        assert scene != loose.truth()
    capsys.readouterr()
    flat = ["synth", "--out", str(tmp_path / "f"), "--n", "1", "--at-rest"]
    assert main(flat) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "relgraph-vision synth: error: --at-rest is an option of --world physics, not flat"
    ]
    with pytest.raises(ValueError, match="at_rest must be True or False"):
        generate_physics(tmp_path / "g", 1, 0, size=64, at_rest="yes", progress=False)


@pytest.mark.slow
def test_physics_export_same_files_with_workers(physics_dataset, tmp_path):
    """Two worker processes write byte-identical files to one process."""
    root = generate_physics(tmp_path / "d", 4, 2, size=SIZE, jobs=2, progress=False)
    for sub in ("JPEGImages", "Annotations", "Grasps", "depth", "masks"):
        for path in sorted((physics_dataset / sub).iterdir()):
            assert (root / sub / path.name).read_bytes() == path.read_bytes(), path.name


@pytest.mark.parametrize(
    "options, word",
    [
        ({"n": 0}, "n must"),
        ({"jobs": 0}, "jobs must"),
        ({"size": 8}, "size"),
        ({"size": 100000}, "4096"),
    ],
)
def test_generate_physics_refuses_bad_arguments(options, word, tmp_path):
    """Bad dataset arguments raise ValueError naming the problem, before any scene is built."""
    arguments = {"n": 1, "progress": False, **options}
    with pytest.raises(ValueError, match=word):
        generate_physics(tmp_path / "d", **arguments)


def test_missing_pybullet_names_the_extra(monkeypatch):
    """Without PyBullet, building a world raises ImportError naming the 'sim' extra."""
    from relgraph_vision.sim import physics

    monkeypatch.setitem(sys.modules, "pybullet", None)
    with pytest.raises(ImportError, match=r"relgraph\[sim\]"):
        physics.PhysicsWorld(0, size=64)


def test_truth_is_cached_until_a_pick():
    """truth() returns the same object until a pick changes the pile."""
    with _stack() as world:
        first = world.truth()
        assert world.truth() is first
        world.pick(_by_id(first, "2"))
        assert world.truth() is not first


def _pen_on_card() -> PhysicsWorld:
    """A pen lying across a card that lies on the table."""
    return PhysicsWorld.from_placements(
        [Placement("card", size=0.5), Placement("pen", yaw=30.0)], size=SIZE
    )


def test_what_lies_on_a_thin_card_is_on_it():
    """A pen on a 3 mm card is on it: the removal threshold shrinks with the support's height
    (the pen drops only 1-2 mm when the card goes)."""
    with _pen_on_card() as world:
        scene = world.truth()
        labels = {o.id: o.label for o in scene.objects}
        pairs = [(labels[r.subject], labels[r.object]) for r in scene.relations]
        assert pairs == [("pen", "card")]


def test_acyclic_drops_the_weakest_edge_of_a_support_cycle():
    """In a support cycle 0 -> 1 -> 2 -> 0 the edge whose removal moved least goes, and an edge
    outside the cycle stays."""
    found = {(0, 1): 0.05, (1, 2): 0.004, (2, 0): 0.02, (3, 0): 0.01}
    assert acyclic(found) == [(0, 1), (2, 0), (3, 0)]
    two = {(0, 1): 0.001, (1, 0): 0.03}  # leaning together: the stronger direction stays
    assert acyclic(two) == [(1, 0)]
    assert acyclic({}) == []


def test_a_lifted_card_takes_the_pen_on_it_along():
    """Picking the card from under a pen lifts the pen too: the pen is disturbed and the pick
    is a collapse; picking the pen first disturbs nothing."""
    with _pen_on_card() as world:
        ids = {o.label: o.id for o in world.truth().objects}
        result = world.pick(_by_id(world.truth(), ids["card"]))
        assert result.picked == ids["card"] and result.disturbed == (ids["pen"],)
        assert result.collapse and result.moved[ids["pen"]][0] > 0.05
    with _pen_on_card() as world:
        ids = {o.label: o.id for o in world.truth().objects}
        result = world.pick(_by_id(world.truth(), ids["pen"]))
        assert result.picked == ids["pen"] and not result.collapse
        assert result.moved[ids["card"]][0] < 0.002


# --- closer looks -----------------------------------------------------------------------------
def _apart() -> PhysicsWorld:
    """Two boxes apart on the table."""
    return PhysicsWorld.from_placements(
        [Placement("box", x=-0.08), Placement("box", x=0.08)], size=SIZE
    )


def _centre(mask: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(mask)
    return float(cols.mean()), float(rows.mean())


def test_a_closer_look_sees_the_point_nearer_and_larger():
    """look(u, v) centres a second camera on the point seen at (u, v), from half the distance:
    that object fills more of the image, nearer, and the view is numbered 1, 2, ..."""
    with _apart() as world:
        far = world.observe_rgbd(None)
        u, v = _centre(far.segmentation == 2)
        near = world.look(u, v, noise=None)
        assert near.view == 1 and near.rgb.shape == far.rgb.shape
        assert near.intrinsics == far.intrinsics
        mine_far, mine_near = far.segmentation == 2, near.segmentation == 2
        assert mine_near.sum() > 2.5 * mine_far.sum()
        assert np.median(near.depth[mine_near]) < 0.7 * np.median(far.depth[mine_far])
        cu, cv = _centre(mine_near)  # the looked-at object is in the middle of the new image
        assert abs(cu - SIZE / 2) < SIZE / 4 and abs(cv - SIZE / 2) < SIZE / 4
        assert world.look(u, v, distance=0.2).view == 2 and world.looks == 3


def test_pick_takes_a_detection_from_the_view_it_was_made_in():
    """A grasp in a closer look's pixels picks the body seen there in that look, though the
    same pixel of the world camera's image shows something else."""
    with _apart() as world:
        far = world.observe_rgbd(None)
        near = world.look(*_centre(far.segmentation == 1), noise=None)
        here = (near.segmentation == 1) & (far.segmentation != 1)
        assert here.any()
        rows, cols = np.nonzero(here)
        k = len(rows) // 2
        grasp = relgraph.Grasp(x=float(cols[k]), y=float(rows[k]), w=4, h=2, theta=0)
        obj = relgraph.SceneObject(id="d", label="box", grasps=(grasp,))
        assert world.pick(obj, view=near).picked == "1"


def test_views_are_checked_and_expire_with_a_pick():
    """A view that does not exist, is not a view, or was taken before the last pick is refused;
    so are pixels off the image and distances beyond the world camera's."""
    from relgraph_vision.sim import WorldTypeError, WorldValueError

    with _apart() as world:
        near = world.look(SIZE / 2, SIZE / 2)
        with pytest.raises(WorldValueError, match="outside"):
            world.look(SIZE + 3, 0)
        with pytest.raises(WorldValueError, match="distance"):
            world.look(1, 1, distance=world.camera.distance * 2)
        with pytest.raises(WorldTypeError, match="u must be a number"):
            world.look("1", 1)
        with pytest.raises(WorldValueError, match="does not exist"):
            world.look(1, 1, view=7)
        with pytest.raises(WorldTypeError, match="view"):
            world.pick(_by_id(world.truth(), "1"), view="1")
        world.pick(_by_id(world.truth(), "2"))
        with pytest.raises(WorldValueError, match="before the last pick"):
            world.pick(_by_id(world.truth(), "1"), view=near)
        with pytest.raises(WorldValueError, match="before the last pick"):
            world.look(1, 1, view=near.view)
        assert world.look(SIZE / 2, SIZE / 2).view == 2  # numbers are never reused


# --- bad calls --------------------------------------------------------------------------------
@pytest.mark.parametrize("obj", [None, "1", {"id": "1"}, 3])
def test_pick_of_a_non_object_is_a_type_error(obj):
    """pick(None | "1" | dict | int) raises the project's TypeError naming what it got."""
    from relgraph_vision.sim import WorldTypeError

    with _stack() as world:
        with pytest.raises(WorldTypeError, match="relgraph.SceneObject") as err:
            world.pick(obj)
        assert isinstance(err.value, TypeError) and isinstance(err.value, relgraph.RelGraphError)


def test_huge_grasps_are_bounded_by_the_image():
    """A grasp 10^12 px wide, or centred 10^12 px off the image, walks the image at most once:
    it returns instead of allocating terabytes (or running for minutes at 4e7 px)."""

    def grasping(x, y, w, theta=0.0):
        grasp = relgraph.Grasp(x=x, y=y, w=w, h=2, theta=theta)
        return relgraph.SceneObject(id="d", label="box", grasps=(grasp,))

    with _stack() as world:
        assert world.pick(grasping(1e12, 5.0, 1e12)).failed  # one finger never meets a body
        assert world.pick(grasping(-1e12, 5.0, 10.0)).failed  # nowhere near the image
        assert world.pick(grasping(1e12, 1e12, 1e12, 45.0)).failed
        assert isinstance(world.pick(grasping(SIZE / 2, 2.0, 4e7)), PickResult)
    with _stack() as world:
        huge_box = relgraph.SceneObject(id="d", label="box", bbox=(-1e12, -1e12, 1e12, 1e12))
        assert world.pick(huge_box).picked in {"1", "2"}


def test_grasp_target_bounded_walk_matches_the_full_walk():
    """Walking only the steps that can fall in the image gives the full walk's answer."""
    rng = np.random.default_rng(5)
    seg = rng.choice([-1, 0, 3, 4], size=(20, 30), p=[0.4, 0.3, 0.2, 0.1])
    uids = frozenset({3, 4})

    def full(grasp):
        import math

        h, w = seg.shape
        x, y, width, _, theta = grasp
        cx, cy = int(round(x)), int(round(y))
        if 0 <= cx < w and 0 <= cy < h and int(seg[cy, cx]) in uids:
            return int(seg[cy, cx])
        ux, uy = math.cos(math.radians(theta)), math.sin(math.radians(theta))
        met = []
        for sign in (-1.0, 1.0):
            hit = None
            for s in np.arange(1.0, width / 2 + 1.0):
                px, py = int(round(x + sign * s * ux)), int(round(y + sign * s * uy))
                if 0 <= px < w and 0 <= py < h and int(seg[py, px]) in uids:
                    hit = int(seg[py, px])
                    break
            met.append(hit)
        return met[0] if met[0] is not None and met[0] == met[1] else None

    for _ in range(3000):
        grasp = [
            rng.uniform(-40, 70),
            rng.uniform(-40, 60),
            rng.uniform(0, 150),
            2.0,
            rng.choice([0.0, 90.0, 180.0, rng.uniform(-180, 180)]),
        ]
        assert grasp_target(seg, grasp, uids) == full(grasp), grasp


@pytest.mark.parametrize("size", ["64", 64.9, True, (64, "64"), (64.0, 64)])
def test_sizes_that_are_not_ints_are_refused(size):
    """PhysicsWorld(size="64" | 64.9 | True) is refused, not converted."""
    from relgraph_vision.sim import WorldTypeError

    with pytest.raises(WorldTypeError, match="size"):
        PhysicsWorld(0, size=size)


def test_a_closed_world_says_so():
    """observe, truth, look and pick after close() raise WorldClosedError."""
    from relgraph_vision.sim import WorldClosedError

    world = _stack()
    box = _by_id(world.truth(), "1")
    world.close()
    for call in (world.observe, world.truth, world.observe_rgbd, lambda: world.look(1, 1)):
        with pytest.raises(WorldClosedError, match="closed"):
            call()
    with pytest.raises(WorldClosedError, match="closed"):
        world.pick(box)
