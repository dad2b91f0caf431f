"""Analytic checks of the forward warp (Algorithm 1)."""

import numpy as np
import pytest
from helpers import FLAT_CAMERA, pose_from, textured_rgb, warp_image

from akfs_log import CameraModel

H, W = 48, 64
CAM = CameraModel(W, H, 50.0, 50.0, (W - 1) / 2, (H - 1) / 2)


def gray_image(seed=0):
    return textured_rgb(H, W, seed)[..., 0].astype(np.float32) / 255.0


def test_identity_pose_reproduces_image_with_full_mask():
    img = gray_image()
    depth = np.random.default_rng(1).uniform(0.5, 5.0, (H, W)).astype(np.float32)
    warped, mask = warp_image(img, depth, CAM, np.eye(4), CAM, np.eye(4))
    assert mask.all()
    np.testing.assert_array_equal(warped, img)


@pytest.mark.parametrize("tx, z", [(0.2, 2.0), (-0.12, 1.5), (0.5, 5.0)])
def test_lateral_translation_shifts_by_fx_tx_over_z(tx, z):
    img = gray_image()
    depth = np.full((H, W), z, np.float32)
    shift = CAM.fx * tx / z  # pixels; the current camera moved +tx, so content moves left
    assert shift == pytest.approx(round(shift))
    s = round(shift)
    warped, mask = warp_image(img, depth, CAM, np.eye(4), CAM, pose_from(translation=(tx, 0, 0)))
    if s > 0:
        np.testing.assert_array_equal(warped[:, : W - s], img[:, s:])
        assert mask[:, : W - s].all() and not mask[:, W - s :].any()
    else:
        np.testing.assert_array_equal(warped[:, -s:], img[:, : W + s])
        assert mask[:, -s:].all() and not mask[:, :-s].any()


def test_pure_rotation_needs_no_depth():
    img = gray_image(2)
    pose = pose_from(rotvec=(0.02, -0.15, 0.05))
    # any depth gives the same targets; a constant one also keeps the z-buffer's order among
    # sources that collide on one target pixel (z' scales with z)
    near = np.full((H, W), 0.7, np.float32)
    far = np.full((H, W), 30.0, np.float32)
    w1, m1 = warp_image(img, near, CAM, np.eye(4), CAM, pose)
    w2, m2 = warp_image(img, far, CAM, np.eye(4), CAM, pose)
    assert m1.mean() > 0.5
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_array_equal(w1, w2)


def test_points_behind_the_camera_are_masked():
    img = gray_image()
    depth = np.full((H, W), 1.0, np.float32)
    # the current camera stands 2 m in front of the keyframe camera, looking the same way:
    # every keyframe point (z = 1) is behind it
    warped, mask = warp_image(img, depth, CAM, np.eye(4), CAM, pose_from(translation=(0, 0, 2.0)))
    assert not mask.any()
    assert not warped.any()


def test_zbuffer_keeps_the_nearest_surface():
    img = np.zeros((H, W), np.float32)
    depth = np.full((H, W), 4.0, np.float32)
    img[:, 20:30] = 1.0  # a near strip at 1 m in front of a far wall
    depth[:, 20:30] = 1.0
    # moving right makes the near strip slide left over the far wall behind it
    warped, _ = warp_image(img, depth, CAM, np.eye(4), CAM, pose_from(translation=(0.1, 0, 0)))
    shift_near = round(CAM.fx * 0.1 / 1.0)  # 5 px
    np.testing.assert_array_equal(warped[:, 20 - shift_near : 30 - shift_near], 1.0)


def test_zbuffer_keeps_the_nearest_surface_written_first():
    """The mirror of the test above: moving left slides the near strip right, over wall pixels
    that come after it in source order, so a z-buffer that let the last write win would show
    the wall there."""
    img = np.zeros((H, W), np.float32)
    depth = np.full((H, W), 4.0, np.float32)
    img[:, 20:30] = 1.0
    depth[:, 20:30] = 1.0
    warped, _ = warp_image(img, depth, CAM, np.eye(4), CAM, pose_from(translation=(-0.1, 0, 0)))
    np.testing.assert_array_equal(warped[:, 25:35], 1.0)  # the strip, 5 px to the right
    assert not warped[:, 36:].any()  # the wall, 1 px to the right (0 on it)


def test_exact_depth_ties_go_to_the_earliest_source_pixel():
    """The documented tie rule. Half the focal length, the same pose, a flat wall: every target
    pixel receives a 2x2 block of source pixels at exactly the same depth (the identity moves
    z by nothing), and takes the first of them in row-major order, the block's top left."""
    img = np.arange(H * W, dtype=np.float32).reshape(H, W) / (H * W)
    depth = np.full((H, W), 2.0, np.float32)
    half = CameraModel(
        W // 2, H // 2, CAM.fx / 2, CAM.fy / 2, (CAM.cx + 0.5) / 2 - 0.5, (CAM.cy + 0.5) / 2 - 0.5
    )
    warped, mask = warp_image(img, depth, CAM, np.eye(4), half, np.eye(4))
    assert mask.all()
    np.testing.assert_array_equal(warped, img[0::2, 0::2])


def test_the_warp_writes_float32_images_and_compares_depths_in_float64():
    """The warped keyframe is float32, like the gray frames SSIM compares it with (float64
    would double the buffers and compile the kernels a second time); the z-buffer is float64."""
    from akfs_log.selection.warp import Warper

    cam = CameraModel(fx=20.0, fy=20.0, cx=8.0, cy=6.0, width=16, height=12)
    src = textured_rgb(12, 16)[..., 0].astype(np.float32) / 255
    warper = Warper()
    warper.warp(src, np.full((12, 16), 2.0, np.float32), cam, np.eye(4), cam, np.eye(4))
    assert warper.warped.dtype == np.float32 and warper.zbuf.dtype == np.float64
    np.testing.assert_array_equal(warper.warped[warper.mask], src[warper.mask])


def test_the_warp_reuses_its_buffers_for_frames_of_one_size():
    """Its results are overwritten by the next warp of the same size (no allocation a frame),
    and made anew for another size."""
    from akfs_log.selection.warp import Warper

    cam = CameraModel(fx=20.0, fy=20.0, cx=8.0, cy=6.0, width=16, height=12)
    src, depth = np.zeros((12, 16), np.float32), np.full((12, 16), 2.0, np.float32)
    warper = Warper()
    warper.warp(src, depth, cam, np.eye(4), cam, np.eye(4))
    first = (warper.warped, warper.zbuf, warper.mask)
    warper.warp(src + 1, depth, cam, np.eye(4), cam, np.eye(4))
    assert all(
        a is b for a, b in zip(first, (warper.warped, warper.zbuf, warper.mask), strict=True)
    )
    assert warper.warped.max() == 1.0
    small = CameraModel(fx=10.0, fy=10.0, cx=4.0, cy=3.0, width=8, height=6)
    warper.warp(src[:6, :8], depth[:6, :8], small, np.eye(4), small, np.eye(4))
    assert warper.warped.shape == (6, 8) and warper.warped is not first[0]


def test_a_warper_warps_with_each_keyframe_camera_s_own_rays():
    """A log whose camera changes: the same Warper, after a warp with one camera, warps with
    another as a new Warper does (its ray tables are kept per camera model)."""
    from akfs_log.selection.warp import Warper

    a = CameraModel(fx=20.0, fy=20.0, cx=8.0, cy=6.0, width=16, height=12)
    b = CameraModel(fx=26.0, fy=26.0, cx=7.5, cy=6.5, width=16, height=12)
    src = textured_rgb(12, 16)[..., 0].astype(np.float32) / 255
    depth, pose = np.full((12, 16), 2.0, np.float32), pose_from(translation=(0.05, 0.0, 0.0))
    reused = Warper()
    for cam in (a, b):
        reused.warp(src, depth, cam, np.eye(4), a, pose)
        fresh = Warper()
        fresh.warp(src, depth, cam, np.eye(4), a, pose)
        np.testing.assert_array_equal(reused.warped, fresh.warped)
        np.testing.assert_array_equal(reused.mask, fresh.mask)


def test_an_image_and_depth_of_different_shapes_are_refused_not_read_past():
    from akfs_log.selection.warp import Warper

    cam, pose = FLAT_CAMERA, np.eye(4)
    with pytest.raises(ValueError, match=r"image \(6, 8\) and depth \(12, 16\) differ in shape"):
        Warper().warp(np.zeros((6, 8)), np.ones((12, 16)), cam, pose, cam, pose)


def test_relative_transforms_are_the_inverse_of_the_current_pose_times_the_keyframe_s():
    from akfs_log.selection.warp import relative_transform, relative_transforms

    rng = np.random.default_rng(4)
    keys = np.stack([pose_from(rng.normal(0, 1, 3), rng.normal(0, 2, 3)) for _ in range(5)])
    curs = np.stack([pose_from(rng.normal(0, 1, 3), rng.normal(0, 2, 3)) for _ in range(5)])
    got = relative_transforms(keys, curs)
    want = np.linalg.inv(curs) @ keys
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert (got[:, 3] == [0.0, 0.0, 0.0, 1.0]).all()  # rigid: exactly
    np.testing.assert_array_equal(relative_transform(keys[2], curs[2]), got[2])
