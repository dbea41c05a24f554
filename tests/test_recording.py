"""io/recording.py: pairing colour with depth by time, frame selection, stream statistics."""

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.io.recording import MAX_COLOR_OFFSET_S, Frame, Selection, StreamStats, _NearestColor


def _pair_all(events):
    """Feed (stream, time) events in file order; returns {depth time: colour time or None}."""
    pairing, pairs, waiting_max = _NearestColor(), [], 0
    for index, (stream, time_s) in enumerate(events):
        frame = Frame(time_s, lambda: None)
        pairs += pairing.depth(index, frame) if stream == "depth" else pairing.color(frame)
        waiting_max = max(waiting_max, len(pairing.waiting))
    pairs += pairing.finish()
    return {d.time_s: (c.time_s if c is not None else None) for _, d, c in pairs}, waiting_max


def test_each_depth_frame_gets_the_nearest_colour_frame():
    events = [("color", 0.00), ("depth", 0.01), ("depth", 0.045), ("color", 0.066), ("depth", 0.08), ("color", 0.133)]
    pairs, _ = _pair_all(events)
    assert pairs == {0.01: 0.0, 0.045: 0.066, 0.08: 0.066}


def test_a_colour_stream_that_stops_early_holds_no_depth_frames_back():
    events = [("color", 0.0)] + [("depth", t / 30) for t in range(200)]
    pairs, waiting_max = _pair_all(events)
    assert len(pairs) == 200 and waiting_max <= 4  # not all 200 frames kept waiting for a colour frame
    assert pairs[0.0] == 0.0 and all(c == 0.0 for c in pairs.values())  # the reader drops those beyond the offset
    assert MAX_COLOR_OFFSET_S < 0.1


def test_selection():
    chosen = [i for i in range(10) if Selection(2, 8, 3).wants(i)]
    assert chosen == [2, 5] and Selection(2, 8, 3).done(8) and not Selection().done(10**6)
    for bad in ((-1, None, 1), (5, 5, 1), (0, None, 0)):
        with pytest.raises(InputError):
            Selection(*bad)


def test_stream_stats_count_gaps_and_dropped_frames():
    stats = StreamStats("depth", "Z16", (480, 640), list(np.r_[np.arange(10), 13, 14, 15] / 30.0))
    report = stats.report()
    assert report["rate_hz"] == pytest.approx(30.0) and report["gaps"] == 1 and report["dropped_frames"] == 3
    assert StreamStats("depth", "Z16", (1, 1), [0.0]).report()["frames"] == 1
