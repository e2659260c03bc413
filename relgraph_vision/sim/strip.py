"""A picture strip of one task episode: what the robot saw and chose before each pick, then the end.

Each panel is :func:`relgraph_vision.draw.draw` of a decision, with the chosen object outlined.
"""

from __future__ import annotations

import cv2
import numpy as np

from relgraph_vision.draw import draw
from relgraph_vision.sim.episodes import Episode

__all__ = ["episode_panels", "episode_strip"]

_CHOSEN = (255, 0, 255)  # the object the policy picks: magenta, unlike draw()'s palette
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _outcome_text(step: dict) -> str:
    if step["picked"] is None:
        return "failed grasp"
    text = f"got {step['picked_label'] or step['picked']}"
    if step["disturbed"]:
        text += f"; {len(step['disturbed'])} moved"
    return text


def _end_text(episode: Episode) -> str:
    if episode.success:
        return f"{episode.target} out, nothing moved"
    return {
        "collapse": "collapse",
        "failed_grasps": "2 failed grasps",
        "pick_limit": "pick limit reached",
        "gave_up": "nothing to pick",
        "target": "target out, with a collapse",
    }[episode.outcome]


def _panel(picture: np.ndarray, lines: list[str], height: int) -> np.ndarray:
    """``picture`` scaled to ``height`` with ``lines`` of caption on white beneath it."""
    h, w = picture.shape[:2]
    width = max(1, round(w * height / h))
    scaled = cv2.resize(picture, (width, height), interpolation=cv2.INTER_AREA)
    scale = 0.38
    line_h = 15
    caption = np.full((line_h * len(lines) + 6, width, 3), 255, np.uint8)
    for n, text in enumerate(lines):
        # shorten until it fits the panel's width
        while text and cv2.getTextSize(text, _FONT, scale, 1)[0][0] > width - 6:
            text = text[:-2] + "~"
        cv2.putText(caption, text, (3, 12 + n * line_h), _FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([scaled, caption])


def episode_panels(episode: Episode, *, height: int = 180) -> list[np.ndarray]:
    """The panels of :func:`episode_strip`, one per decision and the pile at the end.

    Each is uint8 RGB, the picture ``height`` pixels high with its caption below; all have the
    same height (shorter ones are padded with white), so they can also be frames of an
    animation.

    Parameters
    ----------
    episode : Episode
        From :func:`relgraph_vision.sim.episodes.run_episode` with ``frames=True``.
    height : int, default 180
        Height of each panel's picture in pixels (the captions come below).

    Returns
    -------
    list of numpy.ndarray

    Raises
    ------
    ValueError
        If the episode kept no frames, or ``height`` is below 32.

    Examples
    --------
    >>> from relgraph_vision.sim import FlatWorld
    >>> from relgraph_vision.sim.episodes import run_episode
    >>> episode = run_episode(FlatWorld(3, under="tape", size=96), "oracle", frames=True)
    >>> panels = episode_panels(episode, height=64)
    >>> len(panels) == episode.picks + 1, len({p.shape for p in panels})
    (True, 1)
    """
    if not episode.frames:
        raise ValueError("the episode kept no frames: run it with run_episode(..., frames=True)")
    if int(height) < 32:
        raise ValueError(f"height must be at least 32; got {height!r}")
    panels = []
    steps = iter(episode.steps)
    for number, (image, decision, result) in enumerate(episode.frames, 1):
        if decision is None:  # the pile at the end
            lines = ["end", _end_text(episode), ""]
            panels.append(_panel(image, lines, int(height)))
            continue
        picture = draw(image, decision.scene, decision.plan)
        if decision.obj is not None and decision.obj.bbox is not None:
            x1, y1, x2, y2 = (round(c) for c in decision.obj.bbox)
            thick = max(2, round(max(image.shape[:2]) / 160))
            cv2.rectangle(picture, (x1, y1), (x2, y2), _CHOSEN, thick, cv2.LINE_AA)
        if result is None:
            lines = [f"{number}. {decision.note}", "no pick", ""]
        else:
            step = next(steps)
            lines = [f"{number}. {decision.note}", f"pick {step['label']}", _outcome_text(step)]
        panels.append(_panel(picture, lines, int(height)))
    tallest = max(p.shape[0] for p in panels)
    return [
        p
        if p.shape[0] == tallest
        else np.vstack([p, np.full((tallest - p.shape[0], p.shape[1], 3), 255, np.uint8)])
        for p in panels
    ]


def episode_strip(episode: Episode, *, height: int = 180, gap: int = 6) -> np.ndarray:
    """Draw an episode run with ``frames=True`` as one strip of panels, left to right.

    One panel per decision: the image the policy looked at, annotated with the scene it
    decided on (:func:`relgraph_vision.draw.draw`: boxes, relations, plan step numbers; the
    oracle's is the truth), the chosen object outlined in magenta, and a caption with the
    policy's reason and what the pick did. A last panel shows the pile at the end.

    Parameters
    ----------
    episode : Episode
        From :func:`relgraph_vision.sim.episodes.run_episode` with ``frames=True``.
    height : int, default 180
        Height of each panel's picture in pixels (the captions come below).
    gap : int, default 6
        White pixels between panels.

    Returns
    -------
    numpy.ndarray
        uint8 RGB, height ``height`` plus the captions.

    Raises
    ------
    ValueError
        If the episode kept no frames, or ``height`` is below 32.

    Examples
    --------
    >>> from relgraph_vision.sim import FlatWorld
    >>> from relgraph_vision.sim.episodes import run_episode
    >>> episode = run_episode(FlatWorld(3, under="tape", size=96), "oracle", frames=True)
    >>> strip = episode_strip(episode, height=64)
    >>> strip.dtype, strip.shape[1] > 3 * 64
    (dtype('uint8'), True)
    """
    panels = episode_panels(episode, height=height)
    padded = []
    for k, p in enumerate(panels):
        padded.append(p)
        if k < len(panels) - 1:
            padded.append(np.full((p.shape[0], int(gap), 3), 255, np.uint8))
    return np.hstack(padded)
