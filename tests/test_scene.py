"""The scene of a still camera (track.scene) and the choice of the object in it (segment.select_object): hand-made
depth images of a room (floor, back wall) ray-cast exactly, with boxes standing in it."""

import numpy as np
import pytest
from scipy import ndimage

from transfer4d.errors import InputError
from transfer4d.records import Capture
from transfer4d.track.scene import MIN_PLANE_TOLERANCE_M, build_scene, find_planes, sequence_background
from transfer4d.track.segment import select_object
from transfer4d.track.settings import TrackSettings
from transfer4d.track.source import segment_sequence, segment_source

H, W = 96, 128
K = np.array([[110.0, 0.0, W / 2], [0.0, 110.0, H / 2], [0.0, 0.0, 1.0]])
CAMERA_HEIGHT = 1.0  # the floor is y = +1 m (y down)
WALL_Z = 5.0


def _rays():
    rows, cols = np.mgrid[:H, :W].astype(float)
    return (cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1]


def _room() -> np.ndarray:
    """(H, W) depth of a floor 1 m below the camera and a back wall at 5 m."""
    _, y = _rays()
    with np.errstate(divide="ignore"):
        floor_z = np.where(y > 1e-6, CAMERA_HEIGHT / y, np.inf)
    return np.minimum(floor_z, WALL_Z)


def _box(depth: np.ndarray, x0: float, x1: float, height: float, z: float) -> np.ndarray:
    """Paint a fronto-parallel box face at depth z standing on the floor, from x0 to x1 (m), ``height`` m tall."""
    x, y = _rays()
    px, py = x * z, y * z
    face = (px >= x0) & (px <= x1) & (py <= CAMERA_HEIGHT) & (py >= CAMERA_HEIGHT - height) & (z < depth)
    out = depth.copy()
    out[face] = z
    return out


def _sequence(T: int = 6) -> np.ndarray:
    """A mover (0.6 m box walking across at 3 m), a bystander (a tall thin box at 4 m that sways 2 cm) and a
    cabinet in the left corner (reaching the left and bottom sides of the image)."""
    frames = []
    for t in range(T):
        d = _room()
        d = _box(d, -5.0, -0.95, 0.9, 2.0)  # the cabinet: from beyond the left edge of the view, on the floor
        d = _box(d, 0.8 + 0.02 * np.sin(t), 1.2 + 0.02 * np.sin(t), 1.8, 4.0)  # the bystander
        d = _box(d, -0.9 + 0.15 * t, -0.3 + 0.15 * t, 0.6, 3.0)  # the mover
        frames.append(d)
    return np.stack(frames).astype(np.float32)


def _truth_of_mover(t: int) -> np.ndarray:
    return np.isclose(_sequence()[t], 3.0)


def _off_the_floor(depth: np.ndarray) -> np.ndarray:
    """Pixels more than the least plane tolerance above the floor (a band at the feet is floor by design)."""
    _, y = _rays()
    return y * depth < CAMERA_HEIGHT - MIN_PLANE_TOLERANCE_M


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_sequence_background_is_the_room_where_the_mover_passed():
    depth = _sequence()
    background = sequence_background(depth)
    # pixels the mover covered in frame 0 only: 5 of 6 frames see the room there
    passed = _truth_of_mover(0) & ~np.any([_truth_of_mover(t) for t in range(1, 6)], axis=0)
    assert passed.sum() > 50
    assert np.allclose(background[passed], _room()[passed], atol=1e-4)
    depth[:, 0, 0] = 0.0
    assert sequence_background(depth)[0, 0] == 0.0  # never seen


def test_floor_and_back_wall_are_found_and_a_box_face_is_not_a_wall():
    planes = find_planes(sequence_background(_sequence()), K)
    kinds = [p.kind for p in planes]
    assert kinds[0] == "floor" and "wall" in kinds
    floor = planes[0]
    assert np.allclose(floor.normal, [0, -1, 0], atol=1e-3) and floor.offset_m == pytest.approx(-1.0, abs=1e-3)
    wall = next(p for p in planes if p.kind == "wall")
    assert np.allclose(wall.normal, [0, 0, -1], atol=1e-3) and wall.offset_m == pytest.approx(-WALL_Z, abs=1e-3)
    # the cabinet's face (2 m, reaching two sides) has the wall behind it: never a scene plane
    assert not any(p.kind == "wall" and abs(p.offset_m + 2.0) < 0.1 for p in planes)


def test_planes_of_a_body_that_fills_the_view_are_not_scene():
    """A large object with nothing behind it (no background, like a rendered animal) holds no scene plane even
    where its surface is flat: the rest of it lies behind that plane."""
    x, y = _rays()
    depth = np.where((np.abs(x) < 0.5) & (np.abs(y) < 0.4), 2.0 + 3.0 * x**2, 0.0)  # a flank curving away
    depth[np.abs(x) < 0.1] = 2.0  # with a flat strip across the whole image height
    assert find_planes(depth, K) == ()


def test_scene_foreground_leaves_floor_and_wall_out_and_keeps_the_objects():
    depth = _sequence()
    scene = build_scene(depth, K)
    fg = scene.foreground(depth[2], K)
    room = np.isclose(depth[2], _room())
    assert fg[room].mean() < 0.02
    mover = _truth_of_mover(2)
    # a noise-free floor is measured as such: only the bottom centimetre of the mover is floor
    assert fg[mover & _off_the_floor(depth[2])].all() and fg[mover].mean() > 0.97
    assert scene.planes[0].noise_quad < 1e-4
    assert scene.summary()["background"] == "sequence" and scene.summary()["planes"][0]["kind"] == "floor"
    assert build_scene(depth, K, remove_planes=False).planes == ()


def test_the_mover_is_chosen_over_a_bystander_and_a_cabinet_and_the_choice_is_reported():
    depth = _sequence()
    scene = build_scene(depth, K)
    choice = select_object(depth[2], scene.foreground(depth[2], K), scene.moving(depth[2]), erode_px=0)
    assert _iou(choice.mask, _truth_of_mover(2)) > 0.95
    report = choice.report
    assert report["rule"] == "moving" and report["depth_range_m"] == [3.0, 3.0]
    reasons = {tuple(r["depth_range_m"]): r["reason"] for r in report["rejected"]}
    assert reasons[(2.0, 2.0)].endswith("reaches 2 image sides")  # the cabinet
    assert reasons[(4.0, 4.0)] in ("moves less", "does not move")  # the bystander: a 2 cm sway is hardly motion
    assert choice.others is not None and choice.others.explains(depth[2], 0.05)[np.isclose(depth[2], 4.0)].all()


def test_pick_takes_the_bystander_and_a_pick_off_any_object_is_one_clear_error():
    depth = _sequence()
    scene = build_scene(depth, K)
    fg, moving = scene.foreground(depth[0], K), scene.moving(depth[0])
    rows, cols = np.nonzero(np.isclose(depth[0], 4.0))
    picked = select_object(depth[0], fg, moving, pick=(int(rows.mean()), int(cols.mean())), erode_px=0)
    assert picked.report["rule"] == "pick" and np.isclose(depth[0][picked.mask], 4.0).all()
    with pytest.raises(InputError, match="no object there"):
        select_object(depth[0], fg, moving, pick=(2, W // 2), erode_px=0)  # the wall
    with pytest.raises(InputError, match="outside"):
        select_object(depth[0], fg, moving, pick=(H, 0), erode_px=0)


def test_a_given_background_makes_a_still_object_foreground():
    """An object that never moves is part of the sequence's own background (only connectivity finds it), but
    in front of a recording of the empty scene it is foreground outright."""
    still = np.stack([_box(_room(), -0.3, 0.3, 0.6, 3.0)] * 3).astype(np.float32)
    empty = _room().astype(np.float32)
    scene = build_scene(still, K, background_m=empty, background_source="empty.png")
    assert scene.given and scene.summary()["background"] == "empty.png"
    truth = np.isclose(still[0], 3.0)
    moving = scene.moving(still[0])
    assert moving[truth].mean() > 0.9 and not moving[~truth].any()  # all but where it meets the floor
    assert _iou(scene.foreground(still[0], K), truth) > 0.95
    with pytest.raises(InputError, match="background size"):
        build_scene(still, K, background_m=empty[:-1], background_source="empty.png")


def test_segment_sequence_follows_the_mover_and_the_tracker_gets_the_same_source_mask():
    depth = _sequence()
    capture = Capture(depth_m=depth, K=K, frame_names=tuple(f"f{t}" for t in range(len(depth))))
    settings = TrackSettings(erode_px=0, source_frame=2)
    masks, reports = segment_sequence(capture, settings)
    for t in range(len(depth)):
        assert _iou(masks[t], _truth_of_mover(t)) > 0.95, t
    assert reports[2]["rule"] == "moving" and reports[3]["rule"] == "previous frame"
    assert np.array_equal(segment_source(capture, settings).mask, masks[2])


@pytest.fixture(scope="module")
def room_capture(tmp_path_factory):
    """`t4d synth --room --bystander`: a hexapod walking in a room, a person behind it, no masks."""
    from transfer4d.cli import main

    out = tmp_path_factory.mktemp("room") / "cap"
    args = ["synth", "-o", str(out), "--creature", "hexapod", "--frames", "4", "--width", "160", "--height", "144"]
    assert main(args + ["--vertices", "5000", "--noise", "none", "--room", "--bystander"]) == 0
    return out


def test_cli_info_reports_the_scene_and_writes_masks_that_match_the_truth(room_capture, tmp_path, capsys):
    from PIL import Image

    from transfer4d.cli import main
    from transfer4d.io.ground_truth import load_ground_truth
    from transfer4d.metrics.tracking import mask_iou

    masks = tmp_path / "masks"
    assert main(["info", str(room_capture), "--segment", str(masks)]) == 0
    printed = capsys.readouterr().out
    assert "planes      floor at" in printed and "wall at" in printed and "chosen by" in printed
    assert "wrote 4 masks" in printed
    gt = load_ground_truth(room_capture / "gt.npz")
    files = sorted(masks.glob("*.png"))
    assert len(files) == 4
    for t, path in enumerate(files):
        assert mask_iou(np.asarray(Image.open(path)) > 0, gt.pixel_face[t] >= 0) > 0.95, path.name
    assert main(["info", str(room_capture), "--segment", str(masks)]) == 2  # exists: needs --overwrite
    assert "--overwrite" in capsys.readouterr().err


def test_cli_track_records_the_choice_and_takes_pick_and_keep_planes(room_capture, tmp_path, capsys):
    import json

    from PIL import Image

    from transfer4d.cli import main
    from transfer4d.io.ground_truth import load_ground_truth

    out = tmp_path / "track"
    assert main(["track", str(room_capture), "-o", str(out), "--iterations", "3", "--no-metrics"]) == 0
    seg = json.loads((out / "track_metrics.json").read_text())["segmentation"]
    assert seg["rule"] in ("moving", "largest") and seg["planes"][0]["kind"] == "floor"
    assert seg["background"] == "sequence" and seg["pixels"] > 0
    # pick a background pixel right beside the creature: another object than the animal, and no planes removed
    gt = load_ground_truth(room_capture / "gt.npz")
    depth = np.asarray(Image.open(sorted((room_capture / "depth").glob("*.png"))[0]))
    rows, cols = np.nonzero((gt.pixel_face[0] < 0) & (depth > 0))
    row, col = int(rows[0]), int(cols[0])  # the top row: the back wall
    out2 = tmp_path / "picked"
    args = ["track", str(room_capture), "-o", str(out2), "--iterations", "3", "--no-metrics", "--keep-planes"]
    assert main(args + ["--pick", f"{row},{col}"]) == 0
    seg2 = json.loads((out2 / "track_metrics.json").read_text())["segmentation"]
    assert seg2["rule"] == "pick" and seg2["planes"] == []
    assert seg2["depth_range_m"][1] > seg["depth_range_m"][1] + 0.5  # the wall, well behind the creature
    capsys.readouterr()
    for bad in ("12", "a,b", "-1,3", "999,999"):
        assert main(["track", str(room_capture), "-o", str(tmp_path / "x"), "--pick", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("t4d: error:") and "\n" not in err and "--pick" in err, err


def test_a_mask_for_some_frames_wins_there_and_the_scene_does_the_rest():
    depth = _sequence()
    T = len(depth)
    masks = np.zeros(depth.shape, dtype=bool)
    masks[0] = _truth_of_mover(0)
    present = np.zeros(T, dtype=bool)
    present[0] = True
    names = tuple(f"f{t}" for t in range(T))
    capture = Capture(depth_m=depth, K=K, frame_names=names, masks=masks, mask_present=present)
    out, reports = segment_sequence(capture, TrackSettings(erode_px=0))
    assert reports[0]["rule"] == "mask" and np.array_equal(out[0], masks[0])  # the given mask, floor band and all
    assert all(r["rule"] == "previous frame" for r in reports[1:])
    for t in range(1, T):
        assert _iou(out[t], _truth_of_mover(t)) > 0.95, t
    # every frame masked: no scene is built at all
    from transfer4d.track.source import scene_of

    full = Capture(depth_m=depth, K=K, frame_names=capture.frame_names, masks=masks, mask_present=np.ones(T, bool))
    assert scene_of(full, TrackSettings()) is None


def test_edge_flicker_is_not_motion_and_without_motion_the_largest_piece_is_the_subject():
    """A still scene whose only change is a small box's outline flickering between the box and the wall behind
    it (what depth sensors do at depth edges): nothing moves, so the subject is the largest piece, not the box."""
    from transfer4d.track.segment import depth_edges

    frames = []
    for t in range(6):
        d = _box(_room(), -0.6, 0.2, 0.8, 3.0)  # the still animal
        d = _box(d, 0.6, 0.85, 0.4, 2.5)  # a small box beside it
        if t % 2:  # its outline reads the room behind
            ring = np.isclose(d, 2.5) & ~ndimage.binary_erosion(np.isclose(d, 2.5))
            d[ring] = _room()[ring]
        frames.append(d)
    depth = np.stack(frames).astype(np.float32)
    scene = build_scene(depth, K)
    moving = scene.moving(depth[0])
    assert moving[np.isclose(depth[0], 2.5)].sum() >= 30  # the flicker looks like motion...
    assert not (moving & ~depth_edges(depth[0], 0.05)).any()  # ...but only at depth edges
    choice = select_object(depth[0], scene.foreground(depth[0], K), moving, erode_px=0)
    assert choice.report["rule"] == "largest" and np.isclose(depth[0][choice.mask], 3.0).all()
