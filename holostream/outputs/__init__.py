"""From frame store to what people look at: post-processing, exports, compositing, viewer.

Everything streams one view at a time from the frame store. The printer's display calls
:func:`separation`; the CLI hooks in through :func:`holostream.outputs.cli.add_cli`.
"""

from holostream.outputs.composite import composite_background, composite_over
from holostream.outputs.demo import demo_outputs
from holostream.outputs.export import FORMATS, export
from holostream.outputs.postprocess import PostParams, display_view, render_view, separation
from holostream.outputs.source import open_source
from holostream.outputs.viewer import write_viewer

__all__ = ["FORMATS", "PostParams", "composite_background", "composite_over", "demo_outputs",
           "display_view", "export", "open_source", "render_view", "separation",
           "write_viewer"]
