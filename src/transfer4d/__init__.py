"""transfer4d: CPU-first motion capture from one depth camera, retargeted onto any mesh."""

__version__ = "0.3.0"  # part of every stage's settings hash: a release whose stages changed reruns them
