"""Tests of relgraph_vision.sim.episodes: the episode runner, its stop rules, policies and CLI."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

import relgraph
import relgraph_vision.api
from relgraph_vision.cli import main
from relgraph_vision.datasets import SYNTHETIC_CLASSES
from relgraph_vision.sim import (
    CarefulPolicy,
    Decision,
    FlatWorld,
    PickResult,
    episode_strip,
    make_policy,
    run_episode,
    run_episodes,
)
from relgraph_vision.sim import episodes as episodes_module

SUMMARY_KEYS = {
    "world",
    "policy",
    "episodes",
    "options",
    "success_rate",
    "collapse_rate",
    "failed_grasp_rate",
    "mean_picks",
    "mean_picks_oracle",
    "mean_looks",
    "mean_displacement_cm",
    "sensor",
    "ms_per_decision",
    "outcomes",
    "records",
}


# --- a scripted world and policy --------------------------------------------------------------
def _pile() -> relgraph.Scene:
    """A box on a tape (the target), and a cup beside them."""
    return relgraph.Scene(
        objects=[
            {"id": "1", "label": "tape", "bbox": (0, 0, 10, 10)},
            {"id": "2", "label": "box", "bbox": (2, 2, 8, 8)},
            {"id": "3", "label": "cup", "bbox": (20, 20, 30, 30)},
        ],
        relations=[{"subject": "2", "object": "1", "kind": "on"}],
    )


class ScriptedWorld:
    """A world whose picks return the given results in order; the pile never changes."""

    def __init__(self, results, scene=None):
        self.results = list(results)
        self.scene = scene if scene is not None else _pile()
        self.picked = []

    def observe(self):
        return np.zeros((32, 32, 3), np.uint8)

    def truth(self):
        return self.scene

    def pick(self, obj):
        self.picked.append(obj.id)
        return self.results.pop(0) if len(self.results) > 1 else self.results[0]


class Always:
    """A policy that always picks the object with id ``which`` (None: nothing)."""

    name = "always"
    needs_model = False

    def __init__(self, which):
        self.which = which

    def reset(self, world, target):
        self.target = target

    def decide(self, world):
        scene = world.truth()
        obj = None if self.which is None else scene.get(self.which)
        return Decision(obj, scene, note="scripted")


MISS = PickResult(picked=None)


@pytest.mark.parametrize(
    ("results", "outcome", "picks", "failed"),
    [
        ([MISS], "failed_grasps", 2, 2),
        ([MISS, PickResult("3"), MISS, PickResult("3"), MISS, MISS], "failed_grasps", 6, 4),
        ([PickResult("3")], "pick_limit", 6, 0),
        ([PickResult("3"), MISS, PickResult("3")], "pick_limit", 6, 1),
    ],
)
def test_stop_rules_consecutive_failures_and_pick_cap(results, outcome, picks, failed):
    """Two failed grasps in a row end an episode (a success in between resets the count);
    otherwise it stops after 2 x objects picks."""
    episode = run_episode(ScriptedWorld(results), Always("3"), target="tape")
    assert (episode.outcome, episode.picks, episode.failed_grasps) == (outcome, picks, failed)
    assert not episode.success and not episode.collapse
    assert len(episode.steps) == picks and len(episode.decision_ms) == picks


def test_a_collapse_ends_the_episode_even_when_the_target_is_picked():
    """A pick that disturbs anything ends the episode as a collapse, not a success."""
    for picked in ("3", "1"):
        world = ScriptedWorld([PickResult(picked, disturbed=("2",)), PickResult("1")])
        episode = run_episode(world, Always(picked), target="tape")
        assert (episode.outcome, episode.success, episode.collapse) == ("collapse", False, True)
        assert episode.picks == 1 and episode.steps[0]["disturbed"] == ["2"]


def test_picking_the_target_cleanly_is_a_success():
    """The target picked with nothing disturbed ends the episode with success."""
    world = ScriptedWorld([PickResult("3"), PickResult("1")])
    episode = run_episode(world, Always("1"), target="tape")
    assert (episode.outcome, episode.success, episode.picks) == ("target", True, 2)
    assert episode.target_id == "1" and episode.steps[-1]["picked_label"] == "tape"
    assert episode.covered  # the box rests on the tape
    cup = run_episode(ScriptedWorld([PickResult("3")]), Always("3"), target="cup")
    assert not cup.covered and cup.success


def test_a_policy_with_nothing_to_pick_gives_up():
    """When the policy chooses nothing the episode ends at once, with no pick."""
    episode = run_episode(ScriptedWorld([MISS]), Always(None), target="tape")
    assert (episode.outcome, episode.picks, len(episode.decision_ms)) == ("gave_up", 0, 1)


def test_the_target_must_be_named_and_unique():
    """No target label, or a label that is absent or repeated in the pile, is refused."""
    with pytest.raises(ValueError, match="no target"):
        run_episode(ScriptedWorld([MISS]), Always("3"))
    with pytest.raises(ValueError, match="0 objects labelled 'pen'"):
        run_episode(ScriptedWorld([MISS]), Always("3"), target="pen")
    twice = relgraph.Scene(objects=[{"id": "1", "label": "cup"}, {"id": "2", "label": "cup"}])
    with pytest.raises(ValueError, match="2 objects labelled 'cup'"):
        run_episode(ScriptedWorld([MISS], twice), Always("1"), target="cup")


# --- the oracle on flat piles -----------------------------------------------------------------
def test_oracle_retrieves_every_target_in_flat_piles():
    """On flat piles the oracle never collapses and always gets the target out."""
    summary = run_episodes("flat", "oracle", 8, seed=3, size=96, progress=False)
    assert summary["success_rate"] == 1.0 and summary["collapse_rate"] == 0.0
    assert summary["failed_grasp_rate"] == 0.0
    assert summary["mean_picks"] == summary["mean_picks_oracle"] >= 2
    assert all(r["outcome"] == "target" and r["picks"] >= 2 for r in summary["records"])


def test_oracle_episode_is_the_truth_plan():
    """The oracle's picks are exactly relgraph.plan's order to the target on the first truth."""
    world = FlatWorld(5, 2, under="box", size=96)
    order = relgraph.plan(world.truth(), target=world.target).order
    episode = run_episode(world, "oracle")
    assert tuple(s["picked"] for s in episode.steps) == order


def test_summary_keys_and_json():
    """The summary has the agreed keys, one record per episode, and is plain JSON."""
    summary = run_episodes("flat", "oracle", 2, seed=0, size=96, target="cup", progress=False)
    assert SUMMARY_KEYS <= set(summary)
    assert (summary["world"], summary["policy"], summary["episodes"]) == ("flat", "oracle", 2)
    assert [r["index"] for r in summary["records"]] == [0, 1]
    assert all(r["target"] == "cup" for r in summary["records"])
    assert json.loads(json.dumps(summary)) == summary
    assert sum(summary["outcomes"].values()) == 2


def test_run_episodes_takes_a_world_constructor_and_closes_each_world():
    """A constructor with PhysicsWorld's signature works as ``world``; every world is closed."""
    made = []

    class Closing(ScriptedWorld):
        def __init__(self, seed, index=0, *, n_objects=None, mode="stack", under=None, size=320):
            super().__init__([PickResult("2"), PickResult("1")])
            self.args, self.closed = (seed, index, mode, under, size), False
            made.append(self)

        def close(self):
            self.closed = True

    summary = run_episodes(Closing, "oracle", 2, seed=7, target="tape", size=64, progress=False)
    assert summary["world"] == "Closing" and summary["success_rate"] == 1.0
    assert [w.args for w in made] == [(7, 0, "stack", "tape", 64), (7, 1, "stack", "tape", 64)]
    assert all(w.closed for w in made)


def test_episode_targets_are_drawn_per_episode_from_the_seed():
    """Without a target, each episode's label is a synthetic class fixed by (seed, index)."""
    labels = [episodes_module.episode_target(4, i) for i in range(12)]
    assert labels == [episodes_module.episode_target(4, i) for i in range(12)]
    assert set(labels) <= set(SYNTHETIC_CLASSES) and len(set(labels)) > 3
    summary = run_episodes("flat", "oracle", 3, seed=4, size=96, progress=False)
    assert [r["target"] for r in summary["records"]] == labels[:3]


# --- the policies that look -------------------------------------------------------------------
def _detected(scores=(0.9, 0.8)) -> relgraph.Scene:
    """A detection: the box probably rests on the cup; no tape seen."""
    m = np.zeros((2, 2, 3))
    m[:, :, 2] = 1
    m[0, 1] = (0.9, 0.05, 0.05)
    m[1, 0] = (0.05, 0.9, 0.05)
    return relgraph.Scene.from_matrix(
        ["box", "cup"], m, ids=["box-0", "cup-0"], scores=scores, boxes=[(2, 2, 8, 8)] * 2
    )


@pytest.fixture
def fake_detect(monkeypatch):
    """Replace detect() with one returning ``scenes[0]``; returns (calls, scenes)."""
    calls, scenes = [], [_detected()]

    def detect(image, model=None, **kwargs):
        calls.append(image.shape)
        return scenes[0]

    monkeypatch.setattr(relgraph_vision.api, "detect", detect)
    return calls, scenes


def _decide(name, target):
    policy = make_policy(name)
    policy.reset(ScriptedWorld([MISS]), target)
    return policy.decide(ScriptedWorld([MISS]))


def test_closed_picks_the_safest_and_naive_the_most_confident(fake_detect):
    """Target unseen: closed picks what least likely has something on it, naive the top score."""
    fake_detect[1][0] = _detected(scores=(0.7, 0.95))  # the cup, under the box, scores highest
    assert _decide("closed", "tape").obj.id == "box-0"
    assert _decide("naive", "tape").obj.id == "cup-0"


def test_closed_plans_to_a_detected_target(fake_detect):
    """With the target detected, closed picks the first step of relgraph.plan to it."""
    decision = _decide("closed", "cup")
    assert decision.plan.order == ("box-0", "cup-0") and decision.obj.id == "box-0"


def test_open_loop_detects_once_and_gives_up_after_its_plan(fake_detect):
    """open detects once, executes its plan step by step, then has nothing more to pick."""
    calls, _ = fake_detect
    world = ScriptedWorld([PickResult("2"), MISS])  # gets the box, then misses the cup
    episode = run_episode(world, "open", target="cup", model=object())
    assert len(calls) == 1
    assert [s["chosen"] for s in episode.steps] == ["box-0", "cup-0"]
    assert episode.outcome == "gave_up"


def test_open_loop_without_the_target_gives_up_at_once(fake_detect):
    """open with the target undetected has no plan: the episode ends without a pick."""
    episode = run_episode(ScriptedWorld([MISS]), "open", target="tape", model=object())
    assert (episode.outcome, episode.picks) == ("gave_up", 0)


def test_other_policies_are_compared_with_the_oracle_on_a_fresh_copy(fake_detect):
    """For a policy that looks, each pile is built twice: once for it, once for the oracle."""
    made = []

    def world(seed, index=0, **kwargs):
        made.append((seed, index))
        results = [MISS] if len(made) % 2 else [PickResult("2"), PickResult("1")]
        return ScriptedWorld(results)

    summary = run_episodes(world, "naive", 2, seed=1, target="tape", model=object(), progress=False)
    assert made == [(1, 0), (1, 0), (1, 1), (1, 1)]
    assert summary["mean_picks"] == 2 and summary["mean_picks_oracle"] == 2
    assert summary["failed_grasp_rate"] == 1.0 and summary["outcomes"]["failed_grasps"] == 2


def test_looks_are_counted_per_episode(fake_detect):
    """closed and naive look once per decision, open once per episode, the oracle never."""
    world = ScriptedWorld([PickResult("3"), PickResult("2"), PickResult("1")])
    assert run_episode(world, "closed", target="tape", model=object()).looks == 3
    world = ScriptedWorld([PickResult("2"), PickResult("1")])
    assert run_episode(world, "open", target="cup", model=object()).looks == 1
    oracle = run_episode(ScriptedWorld([PickResult("2"), PickResult("1")]), "oracle", target="tape")
    assert oracle.looks == 0


def test_displacement_is_summed_over_objects_and_picks():
    """displacement_cm adds every other object's largest displacement of every pick, in cm."""
    first = PickResult("2", moved={"1": (0.004, 3.0), "3": (0.002, 0.0)})
    second = PickResult("1", moved={"3": (0.001, 1.0)})
    episode = run_episode(ScriptedWorld([first, second]), Always("2"), target="tape")
    assert episode.picks == 2 and episode.displacement_cm == pytest.approx(0.7)


def test_summary_means_of_looks_and_displacement(fake_detect):
    """mean_looks and mean_displacement_cm average the episodes' figures; the table shows them."""

    def world(seed, index=0, **kwargs):
        moved = {"3": (0.01 * (index + 1), 0.0)}
        return ScriptedWorld([PickResult("2", moved=moved), PickResult("1", moved=moved)])

    summary = run_episodes(world, "closed", 2, target="tape", model=object(), progress=False)
    assert summary["mean_looks"] == 2.0 and summary["sensor"] == "rgb"
    assert summary["mean_displacement_cm"] == pytest.approx((2 + 4) / 2)
    header = episodes_module.summary_table([summary]).splitlines()[0]
    assert "looks" in header and "moved cm" in header


def _observation(fill=0, depth=0.5, view=0):
    """A 32 x 32 RGB-D observation: every pixel ``fill``, every depth ``depth`` metres."""
    from relgraph_vision.sim import Observation

    return Observation(
        rgb=np.full((32, 32, 3), fill, np.uint8),
        depth=np.full((32, 32), depth, np.float32),
        segmentation=np.zeros((32, 32), np.int32),
        intrinsics=(40.0, 40.0, 16.0, 15.0),
        table_plane=(0.0, 0.0, -1.0, 0.5),
        view=view,
    )


class DepthWorld(ScriptedWorld):
    """A scripted world with a depth camera."""

    def __init__(self, results):
        super().__init__(results)
        self.rgbd = 0

    def observe_rgbd(self):
        self.rgbd += 1
        return _observation()


class _Config:
    def __init__(self, relation_input):
        self.relation_input = relation_input


class _Model:
    def __init__(self, relation_input):
        self.config = _Config(relation_input)


@pytest.mark.parametrize(
    ("sensor", "relation_input", "rgbd_looks", "gets_depth"),
    [
        (None, "masks+depth", 1, True),  # the world's default: rgbd where there is depth
        ("rgbd", "paper", 1, False),  # a model that reads no depth is not given any
        ("rgb", "masks+depth", 0, False),
    ],
)
def test_the_sensor_decides_whether_detect_gets_depth(
    monkeypatch, sensor, relation_input, rgbd_looks, gets_depth
):
    """rgbd observes through the depth camera and passes depth= to detect only for a depth model."""
    seen = []

    def detect(image, model=None, **kwargs):
        seen.append(kwargs.get("depth"))
        return _detected()

    monkeypatch.setattr(relgraph_vision.api, "detect", detect)
    world = DepthWorld([MISS])
    policy = make_policy("naive", model=_Model(relation_input), sensor=sensor)
    policy.reset(world, "cup")
    policy.decide(world)
    assert world.rgbd == rgbd_looks
    assert (seen[0] is not None) == gets_depth
    if gets_depth:
        assert seen[0].shape == (32, 32) and float(seen[0][0, 0]) == 0.5


def test_rgbd_in_a_world_without_depth_is_refused():
    """sensor='rgbd' with the flat world (no depth camera) is a ValueError naming the world."""
    with pytest.raises(ValueError, match="no depth camera"):
        run_episodes("flat", "closed", 1, sensor="rgbd", model=object(), progress=False)
    with pytest.raises(ValueError, match="sensor must be"):
        make_policy("closed", sensor="lidar")
    policy = make_policy("closed", sensor="rgbd")
    with pytest.raises(ValueError, match="depth camera"):
        policy.reset(ScriptedWorld([MISS]), "tape")


def test_a_pile_that_cannot_be_built_is_listed_not_run():
    """A PileError while building episode i's pile skips it: listed in no_pile, not in the rates."""
    from relgraph_vision.sim import PileError

    def world(seed, index=0, **kwargs):
        if index == 1:
            raise PileError("no pile")
        return ScriptedWorld([PickResult("2"), PickResult("1")])

    summary = run_episodes(world, "oracle", 3, target="tape", progress=False)
    assert summary["no_pile"] == [1] and summary["episodes"] == 2
    assert [r["index"] for r in summary["records"]] == [0, 2] and summary["success_rate"] == 1.0


def test_naive_picks_a_detected_target_first(fake_detect):
    """naive grabs the target whenever it sees it, whatever rests on it."""
    assert _decide("naive", "cup").obj.id == "cup-0"


# --- min_success ------------------------------------------------------------------------------
def test_min_success_is_passed_only_when_set(monkeypatch):
    """relgraph.plan gets min_success only when one is given, and then the value given."""
    seen = []
    real = relgraph.plan

    def plan(scene, target=None, *, min_success=None):
        seen.append(min_success)
        return real(scene, target=target)

    monkeypatch.setattr(relgraph, "plan", plan)
    world = ScriptedWorld([PickResult("2"), PickResult("1")])
    run_episode(world, "oracle", target="tape")
    run_episode(world, "oracle", target="tape", min_success=0.9)
    assert seen[0] is None and seen[-1] == 0.9


def test_min_success_out_of_range_is_refused():
    """A floor outside [0, 1] (or not a number) is a clear ValueError naming the range."""
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        make_policy("oracle", min_success=1.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        make_policy("closed", min_success=True)


# --- the strip --------------------------------------------------------------------------------
def test_episode_strip_has_a_panel_per_decision_and_the_end():
    """The strip is one panel per pick plus the final pile; without frames it is refused."""
    episode = run_episode(FlatWorld(3, under="tape", size=96), "oracle", frames=True)
    strip = episode_strip(episode, height=64, gap=4)
    panels = episode.picks + 1
    assert strip.dtype == np.uint8 and strip.shape[0] > 64
    assert strip.shape[1] == panels * 64 + (panels - 1) * 4
    with pytest.raises(ValueError, match="frames=True"):
        episode_strip(run_episode(FlatWorld(3, under="tape", size=96), "oracle"))


# --- relgraph-vision task ---------------------------------------------------------------------
def _one_line(capsys, *words):
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for word in words:
        assert word in err, err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--world", "mars"], ["--world", "mars"]),
        (["--policy", "greedy"], ["--policy", "greedy"]),
        (["--episodes", "0"], ["--episodes"]),
        (["--episodes", "many"], ["--episodes", "many"]),
        (["--seed", "-1"], ["--seed"]),
        (["--target", "sofa"], ["--target", "sofa"]),
        (["--json", "/no/such/folder/out.json"], ["--json", "does not exist"]),
        (["--min-success", "1.5"], ["--min-success"]),
        (["--size", "16"], ["--size"]),
        (["--size", "100000"], ["--size", "4096"]),
        (["--objects", "1"], ["--objects"]),
        (["--score-threshold", "2"], ["--score-threshold"]),
        (["--model", "/no/such/model.pt"], ["--model"]),
        (["--bogus"], ["--bogus"]),
        (["--sensor", "lidar"], ["--sensor", "lidar"]),
        (["--world", "flat", "--sensor", "rgbd"], ["--sensor rgbd", "no depth camera"]),
        (["--max-looks", "0"], ["--max-looks", "--policy careful", "not closed"]),
        (["--policy", "careful", "--max-looks", "-1"], ["--max-looks -1", "0 to 10"]),
        (["--policy", "careful", "--max-looks", "11"], ["--max-looks 11", "0 to 10"]),
        (["--existence", "none"], ["--existence", "--policy careful", "not closed"]),
        (["--policy", "careful", "--existence", "maybe"], ["--existence", "maybe"]),
        (["--removal", "risk"], ["--removal", "--policy careful", "not closed"]),
        (["--policy", "careful", "--removal", "lowest"], ["--removal", "lowest"]),
    ],
)
def test_task_bad_arguments_exit_2_with_one_line(argv, words, capsys):
    """Every bad argument of `relgraph-vision task` is one line on stderr and exit status 2."""
    assert main(["task", "--world", "flat", *argv]) == 2
    _one_line(capsys, *words)


def test_task_json_is_a_folder(tmp_path, capsys):
    """--json naming a folder is refused before any episode runs."""
    assert main(["task", "--world", "flat", "--json", str(tmp_path)]) == 2
    _one_line(capsys, "is a folder")


def test_task_physics_without_pybullet_names_the_sim_extra(monkeypatch, capsys):
    """--world physics without pybullet exits 2 with one line naming the sim extra."""
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "pybullet" else real(name, *a)
    )
    assert main(["task", "--world", "physics", "--policy", "oracle", "--episodes", "1"]) == 2
    _one_line(capsys, "pybullet", "relgraph[sim]")


def test_task_json_round_trip(tmp_path, capsys):
    """`task --json` prints the table and writes the same summary run_episodes returns."""
    path = tmp_path / "task.json"
    argv = ["task", "--world", "flat", "--policy", "oracle", "--episodes", "2", "--seed", "1"]
    assert main([*argv, "--size", "96", "--json", str(path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ["world", "policy", "episodes"]
    assert "flat" in out.splitlines()[1] and "100.0%" in out.splitlines()[1]
    written = json.loads(path.read_text())
    expected = run_episodes("flat", "oracle", 2, seed=1, size=96, progress=False)
    assert written.pop("model") is None
    for record in written["records"] + expected["records"]:
        for step in record["steps"]:
            del step["ms"]  # wall time differs run to run
        record["decision_ms"] = []
    written.pop("ms_per_decision")
    expected.pop("ms_per_decision")
    assert written == expected


# --- the careful policy -----------------------------------------------------------------------
def _unsure(on, scores, boxes, labels=("tape", "box", "cup")) -> relgraph.Scene:
    """A detection of ``labels`` with P(i on j) = ``on[(i, j)]`` (every other pair: no relation)."""
    n = len(scores)
    m = np.zeros((n, n, 3))
    m[:, :, 2] = 1.0
    for (i, j), p in on.items():
        m[i, j, 0] = m[j, i, 1] = p
    m[:, :, 2] = 1.0 - m[:, :, 0] - m[:, :, 1]
    ids = [f"{label}-{'near' if boxes[0][0] >= 100 else 'far'}" for label in labels[:n]]
    return relgraph.Scene.from_matrix(list(labels[:n]), m, ids=ids, scores=scores, boxes=boxes)


FAR_BOXES = [(0, 0, 10, 10), (2, 2, 8, 8), (20, 20, 30, 30)]
NEAR_BOXES = [(100, 100, 120, 120), (104, 104, 116, 116), (130, 130, 150, 150)]
#: The box and the tape may each rest on the other: no plan to the tape reaches 0.9.
FAR = _unsure({(1, 0): 0.5, (0, 1): 0.4}, (0.9, 0.9, 0.9), FAR_BOXES)
#: Seen closer: the box surely rests on the tape, the tape on nothing.
NEAR = _unsure({(1, 0): 0.99}, (0.95, 0.95, 0.95), NEAR_BOXES)


class LookWorld(ScriptedWorld):
    """A scripted world that can look closer: each look is a new view, its image all ones."""

    def __init__(self, results):
        super().__init__(results)
        self.centres, self.views, self.from_views = [], [], []

    def look(self, u, v, *, view=None, distance=None):
        self.centres.append((u, v))
        self.from_views.append(view)
        return _observation(fill=1, depth=0.4, view=len(self.centres))

    def pick(self, obj, view=None):
        self.views.append(view)
        return super().pick(obj)


class NoLookWorld(ScriptedWorld):
    """A scripted world with one fixed camera, as the flat world."""

    def __init__(self, results):
        super().__init__(results)
        self.tries = 0

    def look(self, u, v, *, view=None, distance=None):
        from relgraph_vision.sim import LookNotSupportedError

        self.tries += 1
        raise LookNotSupportedError("one fixed camera")


@pytest.fixture
def two_views(monkeypatch):
    """detect() answers FAR for the world's image and NEAR for a closer look's (all ones);
    returns the score thresholds it was called with and the two scenes, to change."""
    seen, scenes = [], {"far": FAR, "near": NEAR}

    def detect(image, model=None, score_threshold=0.5, **kwargs):
        seen.append(score_threshold)
        return scenes["near" if image[0, 0, 0] == 1 else "far"]

    monkeypatch.setattr(relgraph_vision.api, "detect", detect)
    return seen, scenes


def _careful(world, **options):
    """One decision of a careful policy that may take one closer look (unless told otherwise)."""
    policy = CarefulPolicy(**{"max_looks": 1, **options})
    policy.reset(world, "tape")
    return policy.decide(world)


def test_careful_looks_closer_below_its_floor_and_picks_through_that_view(two_views):
    """Below the floor it looks at the target's box centre, detects there at 0.05 and plans
    on the closer view; the episode's pick goes through that view."""
    world = LookWorld([PickResult("2"), PickResult("1")])
    decision = _careful(world)
    assert world.centres == [(5.0, 5.0)] and two_views[0] == [0.05, 0.05]
    assert decision.looks == 2 and decision.view == 1 and decision.obj.id == "box-near"
    assert decision.plan.min_success_met and "looked closer" in decision.note
    looking = make_policy("careful", max_looks=1)
    episode = run_episode(LookWorld([PickResult("2"), PickResult("1")]), looking, target="tape")
    assert episode.success and episode.steps[0]["view"] == 1


def test_careful_looks_at_a_pair_worth_it_even_above_its_floor(two_views):
    """With the plan above its floor, a pair on the plan that uncertain_pairs values is looked at,
    the camera centred on the pair's two boxes."""
    two_views[1]["far"] = _unsure({(1, 0): 0.3}, (1.0, 1.0, 1.0), FAR_BOXES)
    world = LookWorld([PickResult("2")])
    decision = _careful(world, min_success=0.6)
    assert world.centres == [(5.0, 5.0)] and decision.view == 1
    two_views[1]["far"] = _unsure(
        {(2, 0): 0.3}, (1.0, 1.0, 1.0), [(0, 0, 10, 10), (40, 40, 50, 50), (10, 0, 30, 20)]
    )
    world = LookWorld([PickResult("2")])
    _careful(world, min_success=0.6)
    assert world.centres == [(15.0, 10.0)]  # the tape's and the cup's boxes together


def test_careful_keeps_the_first_view_when_the_closer_one_misses_the_target(two_views):
    """A closer view without the target changes nothing: the pick is through the world's camera."""
    two_views[1]["near"] = _unsure({}, (0.9,), [(100, 100, 110, 110)], labels=("cup",))
    decision = _careful(LookWorld([MISS]))
    assert decision.looks == 2 and decision.view is None and decision.scene is FAR
    assert "kept the first view" in decision.note


def test_careful_looks_at_most_its_budget_per_decision_and_episode(two_views):
    """max_looks=1: one closer look per decision, two per episode (the budget); the default,
    max_looks=0, takes none."""
    two_views[1]["near"] = FAR  # the closer view is no better: the plan stays below the floor
    world = LookWorld([MISS])
    policy = make_policy("careful", max_looks=1)
    policy.reset(world, "tape")
    looks = [policy.decide(world).looks for _ in range(3)]
    assert looks == [2, 2, 1] and len(world.centres) == 2
    assert _careful(LookWorld([MISS]), max_looks=0).looks == 1
    world = LookWorld([MISS])
    policy = make_policy("careful")
    policy.reset(world, "tape")
    assert policy.decide(world).looks == 1 and world.centres == []
    world = LookWorld([MISS])
    assert _careful(world, max_looks=3, look_budget=3).looks == 4
    assert world.from_views == [None, 1, 2]  # each look centred in the view before it
    with pytest.raises(ValueError, match="max_looks"):
        CarefulPolicy(max_looks=-1)


def test_careful_removes_the_safest_other_object_when_no_plan_reaches_the_floor(two_views):
    """Without a safe plan (and no look to take) it removes the object least likely to carry
    anything: the cup beside the pile, not the box the plan would take first."""
    world = NoLookWorld([MISS])
    decision = _careful(world)
    assert not decision.plan.min_success_met and decision.plan.steps[0].object_id == "box-far"
    assert decision.obj.id == "cup-far" and "likeliest clean removal" in decision.note
    assert decision.looks == 1 and decision.view is None and world.tries == 1


def test_careful_prefers_a_safe_object_that_is_there_to_a_ghost(two_views):
    """Of the safe removals it takes the one likeliest to exist: a knife (0.9) that a 0.06
    ghost may lie on, not the ghost that nothing lies on."""
    labels = ("tape", "box", "cup", "knife")
    on = {(1, 0): 0.5, (0, 1): 0.4, (2, 3): 0.5}
    boxes = [*FAR_BOXES, (40, 40, 50, 50)]
    two_views[1]["far"] = _unsure(on, (0.9, 0.9, 0.06, 0.9), boxes, labels=labels)
    decision = _careful(NoLookWorld([MISS]))
    assert decision.obj.id == "knife-far" and "likeliest clean removal" in decision.note


def test_careful_never_takes_a_risky_pick_while_a_safer_exists(two_views):
    """When every other object's risk exceeds 1 - floor and the target is safer, it picks the
    target; a score weighs each risk (an object that may not exist is a smaller one)."""
    risky = _unsure({(1, 0): 0.2, (0, 1): 0.5}, (0.9, 0.9), FAR_BOXES[:2])
    two_views[1]["far"] = risky  # tape risk 0.18 < box risk 0.45 > 1 - 0.9
    decision = _careful(NoLookWorld([MISS]))
    assert decision.obj.id == "tape-far" and "is the safest pick" in decision.note
    unsure_box = _unsure({(1, 0): 0.2, (0, 1): 0.5}, (0.1, 0.9), FAR_BOXES[:2])
    two_views[1]["far"] = unsure_box  # the tape is unsure now: the box's risk is 0.05
    assert _careful(NoLookWorld([MISS])).obj.id == "box-far"


def test_careful_in_the_flat_world_takes_no_closer_look(two_views):
    """The flat world cannot look: the policy decides on its one image and asks no more."""
    world = FlatWorld(3, under="tape", size=96)
    policy = make_policy("careful")
    policy.reset(world, "tape")
    for _ in range(2):
        decision = policy.decide(world)
        assert decision.looks == 1 and decision.view is None
    assert run_episode(FlatWorld(3, under="tape", size=96), "careful").looks >= 1


def test_task_runs_the_careful_policy(two_views, monkeypatch, capsys):
    """`task --policy careful` runs its episodes, detecting at 0.05 unless told otherwise."""
    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None: object())
    argv = ["task", "--world", "flat", "--policy", "careful", "--episodes", "1", "--size", "96"]
    assert main([*argv, "--target", "tape", "--no-progress"]) == 0
    assert "careful" in capsys.readouterr().out.splitlines()[1]
    assert set(two_views[0]) == {0.05}
    assert main([*argv, "--target", "tape", "--no-progress", "--score-threshold", "0.3"]) == 0
    assert two_views[0][-1] == 0.3


def test_task_max_looks_reaches_the_careful_policy(two_views, monkeypatch, capsys):
    """`task --policy careful --max-looks 1` builds its careful policy with one closer look per
    decision; without the option the policy keeps its default, none."""
    import relgraph_vision.sim.episodes as ep

    made = []
    real = ep.make_policy

    def spy(name, **options):
        policy = real(name, **options)
        made.append(policy.max_looks)
        return policy

    monkeypatch.setattr(ep, "make_policy", spy)
    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None: object())
    argv = ["task", "--world", "flat", "--policy", "careful", "--episodes", "1", "--size", "96"]
    assert main([*argv, "--target", "tape", "--no-progress", "--max-looks", "1"]) == 0
    assert main([*argv, "--target", "tape", "--no-progress"]) == 0
    assert made == [1, 0]


def test_careful_without_existence_plans_as_closed_does(two_views, monkeypatch):
    """existence=False detects at 0.5 and counts every detection as certain: a 0.2-scored box
    that may rest on the tape weighs fully, so the plan takes it off first; with existence
    the box weighs a fifth and the tape alone (success 1 - 0.2 x 0.5) reaches the floor.
    `task --existence none` reaches the policy."""
    two_views[1]["far"] = _unsure({(1, 0): 0.5}, (0.9, 0.2, 0.9), FAR_BOXES)
    unsure = _careful(NoLookWorld([MISS]))
    certain = _careful(NoLookWorld([MISS]), existence=False)
    assert two_views[0] == [0.05, 0.5]
    assert [s.object_id for s in unsure.plan.steps] == ["tape-far"]
    assert unsure.plan.success_probability == pytest.approx(0.9)
    assert [s.object_id for s in certain.plan.steps] == ["box-far", "tape-far"]
    assert certain.obj.id == "box-far"
    with pytest.raises(ValueError, match="existence must be True or False"):
        CarefulPolicy(existence="score")
    with pytest.raises(ValueError, match="existence is an option of the careful policy"):
        make_policy("closed", existence=False)
    import relgraph_vision.sim.episodes as ep

    made, real = [], ep.make_policy
    monkeypatch.setattr(
        ep,
        "make_policy",
        lambda name, **o: made.append(real(name, **o).existence) or real(name, **o),
    )
    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None: object())
    argv = ["task", "--world", "flat", "--policy", "careful", "--episodes", "1", "--size", "96"]
    assert main([*argv, "--target", "tape", "--no-progress", "--existence", "none"]) == 0
    assert main([*argv, "--target", "tape", "--no-progress"]) == 0
    assert made == [False, True]


def test_task_json_records_the_policys_settings(two_views, monkeypatch):
    """A summary names the settings its policy ran with, defaults included, so that a table's
    JSON says which careful variant it measured; the oracle has none."""
    monkeypatch.setattr("relgraph_vision.io.load_model", lambda path=None: object())
    options = {"size": 96, "target": "tape", "progress": False}
    careful = run_episodes("flat", "careful", 1, 0, max_looks=1, existence=False, **options)
    assert careful["options"] == {
        "score_threshold": 0.5,
        "sensor": "rgb",
        "floor": 0.9,
        "max_looks": 1,
        "look_budget": 2,
        "look_value": 0.05,
        "existence": False,
        "removal": "height",
    }
    closed = run_episodes("flat", "closed", 1, 0, score_threshold=0.3, **options)
    assert closed["options"] == {"score_threshold": 0.3, "sensor": "rgb"}
    assert run_episodes("flat", "oracle", 1, 0, **options)["options"] == {}


# --- careful: the removal by height ------------------------------------------------------------
def _grasped(scene: relgraph.Scene, at: dict[str, tuple[float, float]]) -> relgraph.Scene:
    """``scene`` with one grasp on each object named in ``at``, centred where it says."""
    objects = [
        o.model_copy(
            update={"grasps": (relgraph.Grasp(x=at[o.id][0], y=at[o.id][1], w=4, h=2, theta=0),)}
        )
        if o.id in at
        else o
        for o in scene.objects
    ]
    return scene.model_copy(update={"objects": objects})


class HeightWorld(ScriptedWorld):
    """A scripted world with a depth camera looking straight down from 0.5 m: ``heights``
    [32, 32] metres above the table (NaN: no reading) are what it sees."""

    def __init__(self, results, heights):
        super().__init__(results)
        self.heights = heights

    def observe_rgbd(self):
        depth = np.where(np.isnan(self.heights), 0.0, 0.5 - np.nan_to_num(self.heights))
        look = _observation()
        return type(look)(**{**look.__dict__, "depth": depth.astype(np.float32)})


#: FAR with a grasp on each object: at the tape's corner, the box's and the cup's centres.
GRASPED = {"tape-far": (1, 1), "box-far": (5, 5), "cup-far": (25, 25)}


def test_highest_over_takes_the_top_of_the_pile_over_the_target():
    """Among the detections with a grasp overlapping the target, the highest grasp wins (the
    target included); an object off the target does not count, one without a grasp neither;
    ties go to the higher score; no reading anywhere gives None."""
    from relgraph_vision.sim.episodes import highest_over

    scene = _grasped(FAR, {"tape-far": (1, 1), "box-far": (5, 5), "cup-far": (25, 25)})
    heights = np.zeros((32, 32))
    heights[0:4, 0:4], heights[22:29, 22:29] = 0.02, 0.3
    heights[3:8, 3:8] = 0.04  # the box's top, over the tape
    tape = scene.get("tape-far")
    assert highest_over(scene, heights, tape).id == "box-far"
    assert highest_over(scene, heights).id == "cup-far"  # no target: the whole image
    heights[0:3, 0:3] = 0.06  # most of the tape's window
    assert highest_over(scene, heights, tape).id == "tape-far"
    no_box_grasp = _grasped(FAR, {"tape-far": (1, 1), "cup-far": (25, 25)})
    heights[0:3, 0:3] = 0.01
    assert highest_over(no_box_grasp, heights, tape).id == "tape-far"
    level = np.full((32, 32), 0.03)
    unsure = _grasped(_unsure({}, (0.9, 0.95, 0.9), FAR_BOXES), GRASPED)
    assert highest_over(unsure, level, unsure.get("tape-far")).id == "box-far"  # 0.95 > 0.9
    assert highest_over(scene, np.full((32, 32), np.nan), tape) is None


def test_highest_over_weighs_every_good_grasp_and_returns_the_one_to_pick_by():
    """A detection's grasps scored >= 0.5 all count: the box's second grasp, on its high end,
    wins and is the only grasp of the object returned (the caller's scene is unchanged); a
    grasp scored below 0.5 counts only when the detection has no better one."""
    from relgraph_vision.sim.episodes import highest_over

    def grasp(x, y, score=1.0):
        return relgraph.Grasp(x=x, y=y, w=4, h=2, theta=0, score=score)

    box = relgraph.SceneObject(
        id="box", label="box", bbox=(4, 4, 14, 14), grasps=(grasp(6, 6), grasp(12, 12, 0.6))
    )
    tape = relgraph.SceneObject(id="tape", label="tape", bbox=(0, 0, 10, 10), grasps=(grasp(3, 3),))
    scene = relgraph.Scene(objects=[tape, box])
    heights = np.zeros((32, 32))
    heights[0:6, 0:6], heights[9:16, 9:16] = 0.02, 0.06  # the tape's top, the box's high end
    chosen = highest_over(scene, heights, tape)
    assert chosen.id == "box" and chosen.grasps == (grasp(12, 12, 0.6),)
    assert scene.get("box").grasps == box.grasps
    weak = box.model_copy(update={"grasps": (grasp(6, 6), grasp(12, 12, 0.4))})
    assert highest_over(relgraph.Scene(objects=[tape, weak]), heights, tape).id == "tape"
    only_weak = box.model_copy(update={"grasps": (grasp(6, 6, 0.1), grasp(12, 12, 0.4))})
    chosen = highest_over(relgraph.Scene(objects=[tape, only_weak]), heights, tape)
    assert chosen.id == "box" and chosen.grasps == (grasp(12, 12, 0.4),)  # its best grasp


def test_careful_by_height_takes_what_likely_lies_on_a_target_highest_over_itself(two_views):
    """The tape is the highest over itself, but the box (with a grasp) lies on it with more
    than 1 - floor probability, score-weighed: the box goes first (an object leaning on a
    tall target lies lower than its top), once: seen again where it was, it is not taken so
    again in that episode. Where nothing is that likely on it, each object under 0.1 (0.09
    x 0.9; 0.5 x 0.15 for a box unlikely to be there), the tape (the tape may lie on the
    others, so no removal lifts the plan to the floor)."""
    heights = np.zeros((32, 32))
    heights[0:3, 0:3] = 0.06  # the tape's top; the box's grasp (5, 5) is lower
    world = HeightWorld([MISS], heights)
    policy = CarefulPolicy(sensor="rgbd")
    policy.reset(world, "tape")
    two_views[1]["far"] = _grasped(FAR, GRASPED)
    decision = policy.decide(world)
    assert decision.obj.id == "box-far"
    assert decision.note.endswith("tape is the highest over itself, but box likely on it")
    # the box is still there (the pick failed, or it was a reading of nothing): not again
    decision = policy.decide(world)
    assert decision.obj.id == "tape-far" and decision.note.endswith("highest over itself")
    policy.reset(world, "tape")  # a new episode forgets it
    assert policy.decide(world).obj.id == "box-far"
    for on, scores in (
        ({(1, 0): 0.09, (0, 1): 0.4, (2, 0): 0.09, (0, 2): 0.4}, (0.9, 0.9, 0.9)),
        ({(1, 0): 0.5, (0, 1): 0.4, (2, 0): 0.09, (0, 2): 0.4}, (0.9, 0.15, 0.9)),
    ):
        two_views[1]["far"] = _grasped(_unsure(on, scores, FAR_BOXES), GRASPED)
        policy.reset(world, "tape")
        decision = policy.decide(world)
        assert decision.plan.success_probability < 0.9  # no plan reaches the floor
        assert decision.obj.id == "tape-far"
        assert decision.note.endswith("tape is the highest over itself")


def test_careful_by_height_removes_the_highest_object_over_the_target(two_views):
    """No plan reaches the floor: with depth it removes the box lying high over the tape
    (by risk it removed the cup beside the pile); the tape itself once it is the highest;
    without depth, or with removal="risk", the likeliest clean removal as before."""
    two_views[1]["far"] = _grasped(FAR, GRASPED)
    heights = np.zeros((32, 32))
    heights[3:8, 3:8] = 0.05  # the box's top, over the tape
    heights[22:28, 22:28] = 0.10  # the cup beside the pile is taller, but not over the tape
    policy = CarefulPolicy(sensor="rgbd")
    world = HeightWorld([MISS], heights)
    policy.reset(world, "tape")
    decision = policy.decide(world)
    assert decision.obj.id == "box-far" and decision.note.endswith("highest over the tape")
    two_views[1]["far"] = _grasped(FAR, {"tape-far": (1, 1), "cup-far": (25, 25)})
    decision = policy.decide(world)
    assert decision.obj.id == "tape-far" and "tape is the highest over itself" in decision.note
    two_views[1]["far"] = _grasped(FAR, GRASPED)
    for options, world in (
        ({"sensor": "rgbd", "removal": "risk"}, HeightWorld([MISS], heights)),
        ({"sensor": "rgb"}, HeightWorld([MISS], heights)),
        ({"sensor": "rgbd"}, HeightWorld([MISS], np.full((32, 32), np.nan))),
    ):
        policy = CarefulPolicy(**options)
        policy.reset(world, "tape")
        decision = policy.decide(world)
        assert decision.obj.id == "cup-far" and "likeliest clean removal" in decision.note
    with pytest.raises(ValueError, match="removal must be one of height, risk"):
        CarefulPolicy(removal="lowest")
    with pytest.raises(ValueError, match="removal is an option of the careful policy"):
        make_policy("closed", removal="risk")
