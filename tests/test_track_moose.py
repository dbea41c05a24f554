"""The real moose pair (``/work/shared/data/moose_pair``): frame cam1_0015 tracked to cam1_0009, ~100 px apart
with the head lowered and the hind legs spread, is registered as a distant frame to silhouette IoU ≥ 0.9.
Skipped where the data folder is absent (~8 s)."""


from conftest import MOOSE, requires_moose
from transfer4d.track.track import TrackSettings, run_track

pytestmark = requires_moose


def test_moose_pair_is_tracked_to_iou_0_9():
    from transfer4d.io.capture import read_capture

    capture = read_capture(MOOSE)
    source = capture.frame_names.index("cam1_0015")
    target = capture.frame_names.index("cam1_0009")
    out = run_track(capture, settings=TrackSettings(source_frame=source))
    assert out.metrics["distant_frames"] == [target]
    # measured 0.913 (seeds 0–4 of the distant-frame fit: 0.907–0.924); the stage before scored 0.874
    assert out.metrics["iou_per_frame"][target] >= 0.9, out.metrics["iou_per_frame"]
