"""The track stage: non-rigid registration of the incomplete source mesh through a depth video.

The stage's entry points, importable from the package (``from transfer4d.track import run_track``);
loaded on first use, so that importing one module of the package does not load the whole stage.
"""

from __future__ import annotations

import importlib

# names of submodules (``track``, ``transfer``) are not entry points: importing the submodule binds the name to it

_ENTRY_POINTS = {
    "TrackSettings": "transfer4d.track.settings",
    "run_track": "transfer4d.track.track",
    "save_track": "transfer4d.track.track",
    "load_track": "transfer4d.track.track",
}

__all__ = sorted(_ENTRY_POINTS)


def __getattr__(name: str):
    if name in _ENTRY_POINTS:
        return getattr(importlib.import_module(_ENTRY_POINTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
