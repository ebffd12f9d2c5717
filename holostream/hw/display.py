"""Frame display: the sink that hands each separation to the display in the object beam.

:class:`DirectoryDisplay` writes the frame to show into a directory watched by a display
program (a fullscreen viewer on the SLM or monitor), and waits for that program to say
it is on screen. The handshake, all files replaced atomically (write, then rename):

- ``frame-NNNNNN.png``: the image (8-bit greyscale PNG, the display's size);
- ``frame.json``: ``{"seq": N, "file": "frame-NNNNNN.png", "digest": "sha256:…",
  "meta": {…}}``, written after the image;
- ``shown.json``: written by the display program once frame ``N`` is on screen:
  ``{"seq": N, "digest": "sha256:…"}``, the digest of the pixels it decoded.

:meth:`DirectoryDisplay.show` returns the confirmed digest and refuses a mismatch or a
missing confirmation (``display_timeout``). ``holostream.hw.simulators.display`` is
such a program (it only pretends to light a screen). A fullscreen window sink is not
provided: it cannot be tested honestly without a screen.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from holostream.hw.devices import DeviceTimeout, HardwareError, ProtocolError
from holostream.hw.separation import image_digest


def write_atomic(path: Path, data: bytes) -> None:
    """Write then rename, so a reader sees the old file or the new one, never a part
    (no fsync: display files need not survive a power cut)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


class DirectoryDisplay:
    """Show frames through a watched directory; ``wait`` for the program's confirmation."""

    def __init__(self, directory: str | Path, *, timeout: float = 5.0, wait: bool = True) -> None:
        self.directory = Path(directory)
        self.timeout = timeout
        self.wait = wait
        self.seq = 0
        self._last: Path | None = None
        self.shown: list[str] = []

    def connect(self) -> None:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise HardwareError(f"display: cannot use {self.directory}: {exc.strerror}") from None
        with contextlib.suppress(FileNotFoundError):
            state = json.loads((self.directory / "shown.json").read_text())
            self.seq = max(self.seq, int(state.get("seq", 0)))
        with contextlib.suppress(FileNotFoundError, ValueError):
            state = json.loads((self.directory / "frame.json").read_text())
            self.seq = max(self.seq, int(state.get("seq", 0)))

    def show(self, image: np.ndarray, meta: Mapping[str, object]) -> str:
        import io

        from PIL import Image

        if image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError("display images are uint8 (H, W)")
        digest = image_digest(image)
        self.seq += 1
        name = f"frame-{self.seq:06d}.png"
        buffer = io.BytesIO()
        Image.fromarray(image, mode="L").save(buffer, format="PNG", compress_level=1)
        try:
            (self.directory / name).write_bytes(buffer.getvalue())  # announced only after
            write_atomic(self.directory / "frame.json", json.dumps(
                {"seq": self.seq, "file": name, "digest": digest,
                 "meta": dict(meta)}).encode())
        except OSError as exc:
            raise HardwareError(f"display: cannot write {self.directory}: "
                                f"{exc.strerror}") from None
        if self._last is not None:
            with contextlib.suppress(FileNotFoundError):
                self._last.unlink()
        self._last = self.directory / name
        if self.wait:
            self._confirm(digest)
        self.shown.append(digest)
        return digest

    def _confirm(self, digest: str) -> None:
        deadline = time.monotonic() + self.timeout
        path = self.directory / "shown.json"
        while True:
            try:
                state = json.loads(path.read_text())
            except (FileNotFoundError, ValueError):
                state = {}
            if int(state.get("seq", -1)) == self.seq:
                if state.get("digest") != digest:
                    raise ProtocolError(
                        f"display: frame {self.seq} shown with digest {state.get('digest')}, "
                        f"expected {digest}")
                return
            if time.monotonic() > deadline:
                raise DeviceTimeout(
                    f"display: no confirmation that frame {self.seq} is on screen within "
                    f"{self.timeout:g} s (is the display program watching {self.directory}?)")
            time.sleep(0.001)

    def close(self) -> None:
        pass
