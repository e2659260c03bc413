"""One check for every ``device`` argument: a torch device this machine can run the network on.

``detect``, ``detect_batch``, ``load_model``, ``evaluate``, training and the CLIs all call it.
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["check_device"]

_KNOWN = "cpu, cuda, cuda:N or mps"


def check_device(device: Any, *, what: str = "device") -> torch.device:
    """Return ``device`` as a ``torch.device`` after checking that it can run here.

    Parameters
    ----------
    device : str or torch.device
        ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"`` (and any other backend torch knows
        that reports itself available).
    what : str
        How the message names the value (``"--device"`` in a CLI).

    Returns
    -------
    torch.device

    Raises
    ------
    TypeError
        If ``device`` is neither a str nor a ``torch.device``.
    ValueError
        If it is no device name, is ``meta`` (holds no data: nothing can be computed), or
        names a backend or a GPU index this machine does not have.

    Examples
    --------
    >>> check_device("cpu")
    device(type='cpu')
    >>> check_device("bogus")
    Traceback (most recent call last):
    ...
    ValueError: device 'bogus' is not a torch device name (use cpu, cuda, cuda:N or mps)
    >>> check_device("meta")
    Traceback (most recent call last):
    ...
    ValueError: device 'meta' holds no data, so the network cannot run on it (use cpu, cuda, cuda:N or mps)
    """
    if isinstance(device, torch.device):
        parsed = device
    elif isinstance(device, str):
        try:
            parsed = torch.device(device.strip())
        except (RuntimeError, ValueError) as err:
            raise ValueError(
                f"{what} {device!r} is not a torch device name (use {_KNOWN})"
            ) from err
    else:
        raise TypeError(
            f"{what} must be a str such as 'cpu' or 'cuda:0', or a torch.device; "
            f"got {type(device).__name__}"
        )
    kind = parsed.type
    if kind == "cpu":
        return parsed
    if kind == "meta":
        raise ValueError(
            f"{what} {device!r} holds no data, so the network cannot run on it (use {_KNOWN})"
        )
    if kind == "mps":
        available = torch.backends.mps.is_available()
        count = 1 if available else 0
    else:
        backend = getattr(torch, kind, None)
        is_available = getattr(backend, "is_available", None)
        if not callable(is_available):
            raise ValueError(f"{what} {device!r}: this torch cannot run on {kind} (use {_KNOWN})")
        available = bool(is_available())
        count = int(backend.device_count()) if available else 0
    if not available:
        raise ValueError(f"{what} {device!r}: {kind} is not available on this machine")
    if parsed.index is not None and parsed.index >= count:
        raise ValueError(
            f"{what} {device!r}: this machine has {count} {kind} device"
            f"{'s' if count != 1 else ''} (indices 0 to {count - 1})"
        )
    return parsed
