"""transfer4d: CPU-first motion capture from one depth camera, retargeted onto any mesh."""

__version__ = "0.1.0"
