"""The selector's behaviour on rendered scenes: what a user expects to see."""

import numpy as np
import pytest

from akfs_log import AdaptiveSelector, CameraModel, Frame, InputError, SelectorConfig
from akfs_log.synthetic import render_frames


def select(scene, frames, size=(160, 120), **config):
    rendered = list(render_frames(scene, frames=frames, size=size, seed=0))
    result = AdaptiveSelector(SelectorConfig(**config)).run(r.frame for r in rendered)
    return rendered, result


def test_static_sequence_with_sensor_noise_selects_only_the_first_frame():
    _, result = select("static", 60)
    assert result.keyframe_indices == [0]
    errors = [d.error for d in result.decisions[1:]]
    assert 0 < max(errors) < SelectorConfig().theta0  # noise is seen, and stays below theta0


def test_keyframes_appear_when_the_doors_open_and_the_camera_moves():
    rendered, result = select("elevator", 150)
    phases = [r.phase for r in rendered]
    first_dynamic = phases.index("dynamic")
    assert result.keyframe_indices[0] == 0
    waiting = [i for i in result.keyframe_indices[1:] if i < first_dynamic]
    assert waiting == []  # nothing is selected while the robot waits
    after = [i for i in result.keyframe_indices if i >= first_dynamic]
    assert len(after) >= 3


def test_people_crossing_a_still_camera_s_view_are_what_triggers_its_keyframes():
    """The walking scene seen from a camera held still at its first pose: with nobody in the
    room only the first frame is kept; with the people crossing, keyframes come where they fill
    the view (the first large one enters near frame 115) and nowhere else. Rendering is
    deterministic for a seed, so the frames are exact."""
    import dataclasses

    from akfs_log.synthetic import Renderer, build_scene, kinect_camera
    from akfs_log.synthetic.scenes import _furniture

    scene = build_scene("walking", 150)
    start = scene.pose_at(0.0)
    still = dataclasses.replace(scene, pose_at=lambda t: start)
    nobody = dataclasses.replace(still, geometry_at=lambda t: _furniture())
    runs = {}
    for name, s in (("people", still), ("nobody", nobody)):
        rendered = list(Renderer(s, kinect_camera(160, 120), seed=0))
        runs[name] = rendered, AdaptiveSelector().run(r.frame for r in rendered)
    assert runs["nobody"][1].keyframe_indices == [0]
    rendered, result = runs["people"]
    assert result.keyframe_indices == [0, 120, 149]
    for k in result.keyframe_indices[1:]:
        assert rendered[k].dynamic_mask.mean() > 0.1  # people fill a tenth of the view
        assert result.decisions[k].error > SelectorConfig().theta0


def test_scale_option_runs_on_downscaled_frames():
    _, full = select("walking", 40, size=(320, 240))
    _, half = select("walking", 40, size=(320, 240), scale=0.5)
    assert half.frames == full.frames
    assert abs(half.keyframes - full.keyframes) <= max(2, full.keyframes // 2)


def test_debug_images_only_when_asked():
    rendered = list(render_frames("walking", frames=5, size=(64, 48)))
    plain = AdaptiveSelector().run(r.frame for r in rendered)
    assert all(d.debug is None for d in plain.decisions)
    debug = AdaptiveSelector(keep_debug=True).run(r.frame for r in rendered)
    d = debug.decisions[3].debug
    assert d.warped.shape == d.residual.shape == d.ssim.shape == d.mask.shape == (48, 64)
    assert d.mask.mean() == pytest.approx(debug.decisions[3].mask_ratio)
    assert debug.decisions[3].error == plain.decisions[3].error


def test_kfcr():
    _, result = select("static", 20)
    assert result.kfcr == pytest.approx(100 * (1 - 1 / 20))


CAM = CameraModel(8, 6, 5.0, 5.0, 3.5, 2.5)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rgb": np.zeros((6, 8), np.uint8)}, "HxWx3 uint8"),
        ({"rgb": np.zeros((6, 8, 3), np.float32)}, "HxWx3 uint8"),
        ({"rgb": np.zeros((5, 8, 3), np.uint8)}, "camera model"),
        ({"depth": np.zeros((6, 7), np.float32)}, "registered"),
        ({"depth": np.zeros((6, 8), np.uint16)}, "depth scale"),
        ({"pose": np.eye(3)}, "4x4"),
        ({"pose": np.full((4, 4), np.nan)}, "NaN"),
        ({"pose": np.diag([2.0, 1, 1, 1])}, "orthonormal"),
        ({"index": -1}, "non-negative"),
    ],
)
def test_frame_validation_errors_are_clear(change, message):
    args = {
        "index": 0,
        "timestamp_ns": 0,
        "rgb": np.zeros((6, 8, 3), np.uint8),
        "depth": np.ones((6, 8), np.float32),
        "pose": np.eye(4),
        "camera": CAM,
    }
    args.update(change)
    with pytest.raises(InputError, match=message):
        Frame(**args)


def test_float64_depth_is_converted_and_camera_validated():
    f = Frame(0, 0, np.zeros((6, 8, 3), np.uint8), np.ones((6, 8)), np.eye(4), CAM)
    assert f.depth.dtype == np.float32
    with pytest.raises(InputError, match="focal"):
        CameraModel(8, 6, 0.0, 5.0, 3.5, 2.5)
    with pytest.raises(InputError, match="16384"):
        CameraModel(20000, 6, 5.0, 5.0, 3.5, 2.5)
