"""The track stage: non-rigid registration of the incomplete source mesh through a depth video.

The stage's entry points, importable from the package (``from transfer4d.track import run_track``);
loaded on first use, so that importing one module of the package does not load the whole stage.
"""

from __future__ import annotations

from transfer4d._entry_points import lazy_attributes

_ENTRY_POINTS = {
    "TrackSettings": "transfer4d.track.settings",
    "run_track": "transfer4d.track.track",
    "save_track": "transfer4d.track.track",
    "load_track": "transfer4d.track.track",
}

__all__ = sorted(_ENTRY_POINTS)
__getattr__ = lazy_attributes(__name__, _ENTRY_POINTS)
