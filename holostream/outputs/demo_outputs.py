"""What ``holostream demo`` writes after its render: the viewer page and the separations."""

from __future__ import annotations

from pathlib import Path

from holostream.outputs.postprocess import PostParams
from holostream.outputs.sequence import write_separations
from holostream.outputs.source import open_frame_source
from holostream.outputs.viewer import write_viewer


def demo_outputs(frames_path: str | Path, out: str | Path, progress: bool = True
                 ) -> dict[str, Path]:
    """Write ``out/viewer/`` and ``out/separations/`` from a frame store (replacing them)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frames, views = open_frame_source(frames_path)
    post = PostParams()
    return {
        "viewer": write_viewer(frames, views, out / "viewer", post, overwrite=True,
                               progress=progress),
        "separations": write_separations(frames, views, out / "separations", post,
                                         overwrite=True, progress=progress),
    }
