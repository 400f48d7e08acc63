"""Blender's frame range, and a frame range as the command line gives it (--frames A-B). No bpy:
the command line checks its arguments before Blender loads."""

from __future__ import annotations

import re

from ..backend.checks import SceneError, printable

BLENDER_FRAMES = (0, 1048574)  # Blender's range for a scene's start and end frame


def operator_range(start: int, end: int, scene) -> tuple[int, int]:
    """(first, last) of an operator's Start and End, -1 standing for the scene's, within Blender's
    frames; SceneError when one is out of range or the range is empty."""
    lo, hi = BLENDER_FRAMES
    for label, value in (("Start", start), ("End", end)):
        if value != -1 and not lo <= value <= hi:
            raise SceneError(f"{label} must be -1 (the scene's) or a frame from {lo} to {hi}, not {value}")
    first = start if start >= 0 else scene.frame_start
    last = end if end >= 0 else scene.frame_end
    if last < first:
        raise SceneError("the frame range is empty")
    return first, last


def parse_frames(text, scene=None):
    """(first, last) of --frames A-B or A (the scene's range without it), within Blender's."""
    if not text:
        return scene.frame_start, scene.frame_end
    m = re.fullmatch(r"\s*(-?\d{1,12})\s*(?:[-:]\s*(-?\d{1,12}))?\s*", text)
    if not m:
        raise SceneError(f"--frames: expected A-B or A with frames from {BLENDER_FRAMES[0]} to "
                         f"{BLENDER_FRAMES[1]}, got {printable(repr(text))}")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    lo, hi = BLENDER_FRAMES
    if not (lo <= a <= hi and lo <= b <= hi):
        raise SceneError(f"--frames: Blender's frames go from {lo} to {hi}, got {text.strip()}")
    if b < a:
        raise SceneError(f"--frames: the end ({b}) is before the start ({a})")
    return a, b
