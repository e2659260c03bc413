"""Pile generation of the PyBullet world: seeded stacks and drops, redrawn until every object
is visible enough, the requested class lies under another, and unloading disturbs nothing.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from relgraph_vision.datasets.tabletop import MAX_OCCLUSION, SYNTHETIC_CLASSES
from relgraph_vision.sim._bodies import body_mesh, make_body
from relgraph_vision.sim._camera import Camera, draw_camera
from relgraph_vision.sim._truth import FAR, angle, min_area, silhouette_area, support_pairs
from relgraph_vision.sim._world import DISTURB_DEGREES, DISTURB_METRES

__all__ = [
    "PLACE_TRIES",
    "REST_STEPS",
    "STACK_OBJECT",
    "TRIES",
    "UNLOAD_STEPS",
    "generate",
    "unloads_cleanly",
]

# Pile modes (``_world.MODES``): ``pile`` drops objects from above into a small area (as VGN's
# pile scenes); ``stack`` lays them down flat, most onto an earlier object, the ``under`` class
# first.
#: Whole piles tried before giving up.
TRIES = 40
#: Poses tried per object before leaving it out.
PLACE_TRIES = 8
#: In stack mode, chance that an object is put onto an earlier one.
STACK_OBJECT = 0.7
#: Steps of physics (0.5 s) after lifting a load off, in the generation check.
UNLOAD_STEPS = 120
#: Steps of physics (3 s, as long as a pick's lift and carry) a new pile must stay at rest.
REST_STEPS = 720


def yaw_quat(deg: float) -> tuple[float, float, float, float]:
    """The quaternion (x, y, z, w) of a turn by ``deg`` degrees about the vertical."""
    t = math.radians(deg) / 2
    return (0.0, 0.0, math.sin(t), math.cos(t))


def generate(
    world,
    rng: np.random.Generator,
    n: int | None,
    mode: str,
    under: str | None,
    at_rest: bool = True,
) -> bool:
    """Try one pile; True when it meets the request (else the caller tries again).
    ``at_rest=False`` leaves out the 3-s at-rest trial of :func:`unloads_cleanly`."""
    pb, c = world._pb, world._client
    world._reset(rng)
    n = int(rng.integers(2, 6)) if n is None else int(n)
    if under is None:
        labels = [str(x) for x in rng.choice(SYNTHETIC_CLASSES, size=n, replace=False)]
        if n > 2 and rng.random() < 0.15:  # VMRD scenes sometimes hold two of a kind
            labels[-1] = labels[0]
    else:
        others = [x for x in SYNTHETIC_CLASSES if x != under]
        labels = [under] + [str(x) for x in rng.choice(others, size=n - 1, replace=False)]
    specs = [make_body(rng, lab) for lab in labels]
    if under is None and mode == "stack":  # larger objects first, with some shuffling
        area = [
            np.ptp(body_mesh(s)[0][:, :2], axis=0).prod() * rng.uniform(0.5, 1.5) for s in specs
        ]
        specs = [specs[k] for k in np.argsort(area)[::-1]]
    spread = 0.07 * math.sqrt(n)
    world._camera = draw_camera(rng, (0.0, 0.0, 0.02), spread + 0.06, *world._hw)
    check = replace(
        world._camera, height=max(48, world._hw[0] // 4), width=max(48, world._hw[1] // 4)
    )
    for rank, spec in enumerate(specs):
        for _ in range(PLACE_TRIES):
            state = pb.saveState(physicsClientId=c)
            if mode == "pile":
                q = rng.normal(size=4)
                quat = tuple((q / np.linalg.norm(q)).tolist())
                r, t = 0.5 * spread * math.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
                xy = (r * math.cos(t), r * math.sin(t))
                drop = float(rng.uniform(0.03, 0.12))
                if under is not None and rank == 1:  # dropped onto the one to lie under
                    pos, _ = pb.getBasePositionAndOrientation(
                        world._bodies[0].uid, physicsClientId=c
                    )
                    xy = tuple(
                        np.asarray(pos[:2]) + rng.normal(0, 0.3 * world._bodies[0].radius, 2)
                    )
                    drop = float(rng.uniform(0.01, 0.05))  # lower, so it stays on top
            else:
                quat = yaw_quat(rng.uniform(-180, 180))
                drop = 0.002
                onto = None
                if world._bodies and (
                    under is not None and rank == 1 or rng.random() < STACK_OBJECT
                ):
                    onto = (
                        world._bodies[0]
                        if under is not None and rank == 1
                        else world._bodies[int(rng.integers(len(world._bodies)))]
                    )
                if onto is None:
                    r, t = spread * math.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
                    xy = (r * math.cos(t), r * math.sin(t))
                elif under is not None and rank == 1:
                    # Off-centre, so that the one underneath stays partly visible.
                    pos, _ = pb.getBasePositionAndOrientation(onto.uid, physicsClientId=c)
                    r, t = onto.radius * rng.uniform(0.2, 0.7), rng.uniform(0, 2 * np.pi)
                    xy = (pos[0] + r * math.cos(t), pos[1] + r * math.sin(t))
                else:
                    pos, _ = pb.getBasePositionAndOrientation(onto.uid, physicsClientId=c)
                    xy = tuple(np.asarray(pos[:2]) + rng.normal(0, 0.3 * onto.radius, 2))
            body = world._add(rng, spec, xy, quat, drop)
            world._bodies.append(body)
            world._settle()
            ok = not any(world._lost(b) for b in world._bodies) and visible_enough(world, check, 4)
            pb.removeState(state) if ok else None
            if ok:
                break
            world._bodies.pop()
            pb.removeBody(body.uid, physicsClientId=c)
            pb.restoreState(state, physicsClientId=c)
            pb.removeState(state)
    if len(world._bodies) < 2:
        return False
    world._aim(rng)
    if any(world._lost(b) for b in world._bodies):
        return False
    # The physics tests in the order they always ran: each puts every body back where it was,
    # but not every bit of the physics state (a rest test run after the removal test can
    # decide otherwise than one run before it). Only for a pile that passes them (most
    # rejects still creep) the image and the rest of the truth: rendering moves nothing, so
    # drawing it last changes no outcome and spares the image of every rejected pile.
    pairs = support_pairs(pb, c, world._bodies)
    if under is not None:
        ids = [b.id for b in world._bodies if b.spec.label == under]
        if len(ids) != 1 or not any(world._bodies[j].id == ids[0] for _, j in pairs):
            return False
    loads = sorted({world._bodies[i].id for i, _ in pairs}, key=int)
    if not unloads_cleanly(world, loads, at_rest=at_rest):
        return False
    world._ensure_truth(pairs)
    least = min_area(world._hw)
    return not any(occ > MAX_OCCLUSION or area < least for occ, area in world._occlusion.values())


def unloads_cleanly(world, loads: list[str], at_rest: bool = True) -> bool:
    """True when the pile is at rest and lifting each object of ``loads`` (truth ids of the
    objects that rest on another, in order) disturbs nothing else; ``at_rest=False`` leaves
    the at-rest trial out (a still image's truth does not need it, a pick does).

    A pile that still creeps (a wallet slowly rolling the pen it lies on) would "disturb"
    objects during any later pick. A support held in place only by its load (a screwdriver
    on a pen, pinned by a box on top; a mouse rocked onto its edge by a leaning box) springs
    back when the load goes: no pick order is then safe and the on/under truth cannot say
    so. Such piles are drawn again.
    """
    pb, c = world._pb, world._client
    # First nothing lifted: the pile must stay put. One snapshot for every trial, taken once:
    # the physics after a restore keeps a trace of what ran before it, so each trial must
    # follow the same trials, from the same snapshot, as it always has.
    loaded: list[str | None] = [None, *loads] if at_rest else list(loads)
    state = pb.saveState(physicsClientId=c)
    try:
        for oid in loaded:
            pb.restoreState(state, physicsClientId=c)
            body = next((b for b in world._bodies if b.id == oid), None)
            before = {
                b.id: pb.getBasePositionAndOrientation(b.uid, physicsClientId=c)
                for b in world._bodies
            }
            if body is not None:
                body.hold(pb, c)
                pb.resetBasePositionAndOrientation(body.uid, FAR, (0, 0, 0, 1), physicsClientId=c)
            for _ in range(REST_STEPS if body is None else UNLOAD_STEPS):
                pb.stepSimulation(physicsClientId=c)
            if body is not None:
                body.free(pb, c)
            # Creep is slow, and a pick lasts seconds: at rest means within 1 mm and 2 degrees
            # over as long as a pick takes.
            metres, degrees = (
                (0.001, 2.0) if body is None else (DISTURB_METRES / 2, DISTURB_DEGREES / 2)
            )
            for b in world._bodies:
                if b is body:
                    continue
                pos, orn = pb.getBasePositionAndOrientation(b.uid, physicsClientId=c)
                p0, q0 = before[b.id]
                if np.linalg.norm(np.subtract(pos, p0)) > metres or angle(q0, orn) > degrees:
                    return False
        return True
    finally:
        pb.restoreState(state, physicsClientId=c)
        pb.removeState(state)


def visible_enough(world, camera: Camera, least: float) -> bool:
    """Every body shows at least ``least`` pixels and no more than ``MAX_OCCLUSION`` is hidden."""
    _, _, seg = world._render(camera, shadow=False)  # the mask only: shadows change nothing
    counts = np.bincount(seg[seg >= 0].reshape(-1), minlength=1)
    for b in world._bodies:
        visible = int(counts[b.uid]) if b.uid < len(counts) else 0
        if visible < least:  # too few pixels: no need to draw the whole silhouette
            return False
        full = silhouette_area(world._pb, world._client, b, camera)
        if 1.0 - visible / max(full, 1) > MAX_OCCLUSION:
            return False
    return True
