"""A display program for :class:`~holostream.hw.display.DirectoryDisplay`
(``python -m holostream.hw.simulators.display --dir DIR --log LOG``).

Watches ``DIR/frame.json``; for each new frame it decodes the PNG, checks its digest,
waits ``--latency`` s (the time a real display takes to put a frame on screen), writes
``DIR/shown.json`` and logs a ``shown`` event (``seq``, ``digest``, ``t``): the frame is
on screen from ``t`` until the next ``shown``. It exits on SIGTERM or SIGINT, and when
the process that started it dies.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from holostream.hw.display import write_atomic
from holostream.hw.separation import image_digest
from holostream.hw.simulators.base import EventLog


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", required=True)
    parser.add_argument("--log")
    parser.add_argument("--latency", type=float, default=0.0)
    parser.add_argument("--poll", type=float, default=0.001)
    args = parser.parse_args(argv)
    from PIL import Image

    directory = Path(args.dir)
    directory.mkdir(parents=True, exist_ok=True)
    log = EventLog(args.log)
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    signal.signal(signal.SIGINT, lambda *_: running.__setitem__(0, False))
    last = -1
    parent = os.getppid()
    log("ready", dir=str(directory))
    try:
        while running[0]:
            if os.getppid() != parent:  # whoever started us died: do not linger
                log("orphaned")
                break
            try:
                state = json.loads((directory / "frame.json").read_text())
            except (FileNotFoundError, ValueError):
                time.sleep(args.poll)
                continue
            seq = int(state.get("seq", -1))
            if seq == last:
                time.sleep(args.poll)
                continue
            try:
                with Image.open(directory / state["file"]) as image:
                    pixels = np.asarray(image.convert("L"))
            except (FileNotFoundError, OSError, KeyError):
                time.sleep(args.poll)
                continue
            digest = image_digest(pixels)
            if digest != state.get("digest"):
                log("mismatch", seq=seq, digest=digest, announced=state.get("digest"))
            if args.latency:
                time.sleep(args.latency)
            log("shown", seq=seq, digest=digest, meta=state.get("meta", {}))
            write_atomic(directory / "shown.json",
                         json.dumps({"seq": seq, "digest": digest}).encode())
            last = seq
    finally:
        log("exit")
        log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
