"""From frame store to what people look at: post-processing, exports, compositing, viewer.

Everything streams one view at a time from the frame store. The printer's display calls
:func:`separation`; the commands are in ``holostream/cli/outputs.py``.
"""

from holostream.outputs.composite import composite_background, composite_over
from holostream.outputs.demo_outputs import demo_outputs
from holostream.outputs.export import EXPORT_FORMATS, export
from holostream.outputs.postprocess import PostParams, display_view, render_view, separation
from holostream.outputs.source import open_frame_source
from holostream.outputs.viewer import write_viewer

__all__ = ["EXPORT_FORMATS", "PostParams", "composite_background", "composite_over", "demo_outputs",
           "display_view", "export", "open_frame_source", "render_view", "separation",
           "write_viewer"]
