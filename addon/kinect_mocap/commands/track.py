"""`kinect-mocap track`: the open skeleton tracker (``tracker/command.py``; no Blender needed)."""
from __future__ import annotations

from ..tracker.command import HELP, add_arguments, run  # noqa: F401
