"""The small interfaces the exposure job drives, and the hardware error family.

A job needs three things: a :class:`Stage` that places the slit (or plate), a
:class:`Shutter` that times each exposure, and a :class:`Display` that shows the view's
separation in the object beam. Drivers (``grbl``, ``sc10``, ``smc100``, ``display``)
implement them; one object may be both stage and shutter (a GRBL controller).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np

from holostream.errors import HolostreamError


class HardwareError(HolostreamError):
    """A device fault: no reply, a bad reply, an error or alarm, a lost connection."""

    exit_code = 3


class DeviceTimeout(HardwareError):
    """A device did not answer in time."""


class DeviceDisconnected(HardwareError):
    """The serial port went away (unplugged, device reset) and could not be reopened."""


class ProtocolError(HardwareError):
    """A reply that does not parse: garbled, out of step, or not what was asked for."""


class DeviceReplyError(HardwareError):
    """The device understood the line and refused it (``error:N``, ``CMD_ARG_INVALID``…)."""


class DeviceAlarm(HardwareError):
    """The device entered an alarm or fault state (limit hit, interlock, following error)."""


def unprefixed(exc: BaseException | str, name: str) -> str:
    """``exc``'s message without a leading ``NAME:`` (to quote it after our own prefix)."""
    text = str(exc)
    while text.startswith(f"{name}:"):
        text = text[len(name) + 1:].lstrip()
    return text


@runtime_checkable
class Stage(Protocol):
    """Motorised axes in stage coordinates (mm)."""

    axes: tuple[str, ...]

    def connect(self) -> None:
        """Open the port, check the device, make it ready to move (homing if needed)."""

    def travel(self) -> Mapping[str, tuple[float, float]]:
        """The device's own travel limits per axis (mm), as far as it reports them."""

    def move_to(self, target: Mapping[str, float]) -> Mapping[str, float]:
        """Move and wait until stopped at ``target``; returns the position reached."""

    def position(self) -> Mapping[str, float]:
        """The current position."""

    def stop(self) -> None:
        """Stop motion now (best effort; used on faults)."""

    def close(self) -> None:
        """Release the port."""


@runtime_checkable
class Shutter(Protocol):
    """A shutter that can time an exposure itself."""

    def connect(self) -> None: ...

    def quantum(self) -> float:
        """The exposure-time resolution (s): exposures are multiples of it."""

    def prepare(self, seconds: float) -> None:
        """Set the controller up for an exposure of ``seconds``, shutter still closed (a
        fault here exposed nothing); :meth:`expose` then only opens it."""

    def expose(self, seconds: float) -> float:
        """Open for ``seconds`` (timed by the controller), return when closed again."""

    def close_shutter(self) -> None:
        """Close now, even mid-exposure, reconnecting if needed; raise if not sure."""

    def is_closed(self) -> bool: ...

    def close(self) -> None:
        """Release the port (the shutter stays closed)."""


@runtime_checkable
class Display(Protocol):
    """Shows one image (uint8, (H, W)) in the object beam."""

    def connect(self) -> None: ...

    def show(self, image: np.ndarray, meta: Mapping[str, object]) -> str:
        """Show ``image``; return once it is on screen, with the digest of what is shown."""

    def close(self) -> None: ...
