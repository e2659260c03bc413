"""The VMRD class list, shared by the model config and the dataset loaders.

Its own module so that the datasets need not import the network to know the classes.
"""

from __future__ import annotations

__all__ = ["VMRD_CLASSES"]

#: The 31 VMRD object classes, in the dataset's order (label k is ``VMRD_CLASSES[k - 1]``,
#: 0 is background).
VMRD_CLASSES: tuple[str, ...] = (
    "box", "banana", "notebook", "screwdriver", "toothpaste", "apple", "stapler",
    "mobile phone", "bottle", "pen", "mouse", "umbrella", "remote controller", "cans",
    "tape", "knife", "wrench", "cup", "charger", "badminton", "wallet", "wrist developer",
    "glasses", "pliers", "headset", "toothbrush", "card", "paper", "towel", "shaver", "watch",
)  # fmt: skip
