"""The transfer stage: embed the motion skeleton into a target mesh, skin it, retarget the motion, export.

The stage's entry points, importable from the package (``from transfer4d.transfer import run_transfer``);
loaded on first use, so that importing one module of the package does not load the whole stage.
"""

from __future__ import annotations

from transfer4d._entry_points import lazy_attributes

_ENTRY_POINTS = {
    "TransferSettings": "transfer4d.transfer.transfer",
    "run_transfer": "transfer4d.transfer.transfer",
}

__all__ = sorted(_ENTRY_POINTS)
__getattr__ = lazy_attributes(__name__, _ENTRY_POINTS)
