"""``t4d bench``: the published evaluation protocol on synthetic captures (and ``.anime`` files), one command.

- :mod:`transfer4d.bench.suites` — the sequence lists (``tiny``, ``quick``, ``full``) with fixed seeds;
- :mod:`transfer4d.bench.runner` — one sequence's job (synth, pipeline, baselines) and the process pool;
- :mod:`transfer4d.bench.report` — ``results.csv``, ``summary.md`` and ``report.html`` (inline SVG plots).
"""

from transfer4d.bench.runner import run_sequence, run_suite
from transfer4d.bench.suites import SUITES, SequenceSpec, anime_sequences, suite

__all__ = ["SUITES", "SequenceSpec", "anime_sequences", "run_sequence", "run_suite", "suite"]
