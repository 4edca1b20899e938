"""Tests of maskcontrol.motion.render: files that read back, pictures that show the right thing in the
right place."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from maskcontrol.errors import InputError
from maskcontrol.motion import render, skeleton


def rest_pose() -> np.ndarray:
    """(22, 3) the canonical rest pose, pelvis above the origin, lowest joint on the floor, facing +Z."""
    pose = np.zeros((skeleton.NUM_JOINTS, 3))
    for joint in range(1, skeleton.NUM_JOINTS):
        pose[joint] = pose[skeleton.PARENTS[joint]] + skeleton.CANONICAL_OFFSETS[joint]
    pose[:, 1] -= pose[:, 1].min()
    return pose


def translated(offsets: np.ndarray) -> np.ndarray:
    """(T, 3) pelvis offsets -> (T, 22, 3) the rest pose moved by them."""
    return rest_pose()[None] + np.asarray(offsets, dtype=np.float64)[:, None, :]


def walk(num_frames: int, metres: float) -> np.ndarray:
    """(T, 22, 3) the rest pose gliding `metres` along +Z."""
    offsets = np.zeros((num_frames, 3))
    offsets[:, 2] = np.linspace(0.0, metres, num_frames)
    return translated(offsets)


def colour_mask(image: np.ndarray, colour: str, tolerance: float = 30.0) -> np.ndarray:
    """(H, W) pixels of the (H, W, 3) image within `tolerance` of the '#rrggbb' colour."""
    rgb = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], dtype=np.float64)
    return np.linalg.norm(image[..., :3].astype(np.float64) - rgb, axis=-1) < tolerance


def on_white(colour: str, alpha: float) -> str:
    """The '#rrggbb' colour drawn with the given opacity over white."""
    rgb = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], dtype=np.float64)
    blended = np.round(255 * (1 - alpha) + rgb * alpha).astype(int)
    return "#" + "".join(f"{value:02x}" for value in blended)


def centroid(mask: np.ndarray) -> np.ndarray:
    """(row, column) mean of the True pixels of a mask that has some."""
    rows, columns = np.nonzero(mask)
    assert len(rows) > 0, "the colour does not appear"
    return np.array([rows.mean(), columns.mean()])


def body_pixels(image: np.ndarray) -> np.ndarray:
    """(H, W) pixels in any of the limb colours (the spine is grey like the text, so it is left out)."""
    masks = [colour_mask(image, CHAIN) for name, CHAIN in render.CHAIN_COLOURS.items() if name != "spine"]
    return np.logical_or.reduce(masks)


def read_frames(path: Path) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of a video or gif."""
    return np.asarray(iio.imread(path, index=None))[..., :3]


# ------------------------------------------------------------------------------------------------------------
# Files


def test_mp4_reads_back_with_one_frame_per_pose_and_the_fps(tmp_path: Path) -> None:
    path = tmp_path / "walk.mp4"
    returned = render.render_animation(walk(12, 1.0), path, fps=10, size=128)
    assert returned == path
    frames = read_frames(path)
    assert frames.shape == (12, 128, 128, 3)
    assert iio.immeta(path, plugin="FFMPEG")["fps"] == pytest.approx(10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.mp4"]  # no temporary file left behind


def test_gif_reads_back_and_size_is_rounded_up_to_the_codec_block(tmp_path: Path) -> None:
    path = tmp_path / "nested" / "walk.GIF"  # missing folders are created, the suffix's case does not matter
    render.render_animation(walk(5, 0.5), path, size=100)
    assert read_frames(path).shape == (5, 112, 112, 3)


def test_frames_change_when_the_body_moves_and_not_when_it_stands_still(tmp_path: Path) -> None:
    still, moving = tmp_path / "still.gif", tmp_path / "moving.gif"
    render.render_animation(translated(np.zeros((6, 3))), still, size=160, camera="fixed")
    render.render_animation(walk(6, 1.5), moving, size=160, camera="fixed")
    above_clock = slice(0, 120)  # the frame counter changes every frame; leave it out
    still_frames = read_frames(still)[:, above_clock].astype(int)
    moving_frames = read_frames(moving)[:, above_clock].astype(int)
    assert np.abs(still_frames - still_frames[:1]).max() == 0
    assert all(np.abs(moving_frames[i] - moving_frames[0]).max() > 100 for i in range(1, 6))


def test_mp4_frames_of_a_still_body_are_near_identical(tmp_path: Path) -> None:
    path = tmp_path / "still.mp4"
    render.render_animation(translated(np.zeros((8, 3))), path, size=160)
    frames = read_frames(path)[:, :120].astype(float)  # above the frame counter
    assert np.abs(frames - frames[:1]).mean() < 1.0


# ------------------------------------------------------------------------------------------------------------
# What the pictures show


@pytest.mark.parametrize("camera", render.CAMERA_MODES)
def test_the_body_is_upright_and_seen_from_the_front(tmp_path: Path, camera: str) -> None:
    path = tmp_path / "pose.gif"
    render.render_animation(translated(np.zeros((1, 3))), path, camera=camera)
    frame = read_frames(path)[0]
    right_arm = centroid(colour_mask(frame, render.CHAIN_COLOURS["right_arm"]))
    left_arm = centroid(colour_mask(frame, render.CHAIN_COLOURS["left_arm"]))
    right_leg = centroid(colour_mask(frame, render.CHAIN_COLOURS["right_leg"]))
    left_leg = centroid(colour_mask(frame, render.CHAIN_COLOURS["left_leg"]))
    head = centroid(colour_mask(frame, render.CHAIN_COLOURS["spine"]) & (np.arange(480)[:, None] < 440))
    assert head[0] < right_arm[0] < right_leg[0]  # rows grow downwards: head above arms above legs
    # Seen from the front, the body's left (+X) is on the image's right.
    assert left_arm[1] > right_arm[1]
    assert left_leg[1] > right_leg[1]


def test_a_body_moved_to_plus_x_appears_right_and_to_minus_x_left(tmp_path: Path) -> None:
    path = tmp_path / "sides.gif"
    offsets = np.array([[1.5, 0.0, 0.0], [-1.5, 0.0, 0.0]])
    render.render_animation(translated(offsets), path, camera="fixed", trail=False)
    at_plus_x, at_minus_x = read_frames(path)
    width = at_plus_x.shape[1]
    assert centroid(body_pixels(at_plus_x))[1] > width / 2
    assert centroid(body_pixels(at_minus_x))[1] < width / 2


def test_follow_camera_keeps_a_walking_body_in_place_and_fixed_camera_does_not(tmp_path: Path) -> None:
    motion = walk(20, 4.0)
    columns = {}
    for camera in render.CAMERA_MODES:
        path = tmp_path / f"{camera}.gif"
        render.render_animation(motion, path, camera=camera, trail=False)
        frames = read_frames(path)
        columns[camera] = [centroid(body_pixels(frames[i]))[1] for i in (0, -1)]
    assert abs(columns["follow"][0] - columns["follow"][1]) < 15
    assert abs(columns["fixed"][0] - columns["fixed"][1]) > 60


def test_targets_with_nan_are_drawn_and_the_current_ones_highlighted(tmp_path: Path) -> None:
    motion = walk(10, 1.0)
    targets = np.full_like(motion, np.nan)
    targets[5, skeleton.RIGHT_WRIST] = motion[5, skeleton.RIGHT_WRIST] + [0.0, 0.5, 0.3]
    targets[8, skeleton.PELVIS] = motion[8, skeleton.PELVIS]
    targets[2, skeleton.HEAD, 1] = 2.0  # only partly given: treated as free
    path = tmp_path / "targets.gif"
    render.render_animation(motion, path, targets=targets)
    frames = read_frames(path)
    faint_purple = on_white(render.TARGET_COLOUR, 0.4)
    assert all(
        colour_mask(frame, faint_purple, tolerance=25).sum() >= 8 for frame in frames
    )  # shown throughout
    purple = [colour_mask(frame, render.TARGET_COLOUR, tolerance=40).sum() for frame in frames]
    assert purple[5] > 2 * purple[4]  # the current frame's target is ringed and linked to its joint
    assert purple[5] > 2 * purple[6]


def test_obstacles_and_regions_are_drawn(tmp_path: Path) -> None:
    motion = walk(3, 0.5)
    path = tmp_path / "scene.gif"
    render.render_animation(
        motion,
        path,
        camera="fixed",
        obstacles=[
            {"type": "sphere", "center": [1.0, 0.5, 1.0], "radius": 0.3},
            {"type": "box", "min": [-1.5, 0.0, 0.5], "max": [-1.0, 1.0, 1.0]},
        ],
        regions=[[[0.5, -1.0], [1.5, -1.0], [1.5, -0.5], [0.5, -0.5]]],
    )
    plain = tmp_path / "plain.gif"
    render.render_animation(motion, plain, camera="fixed")
    frame, plain_frame = read_frames(path)[0], read_frames(plain)[0]
    region_fill = on_white(render.REGION_COLOUR, 0.3)
    assert colour_mask(frame, region_fill, tolerance=20).sum() > 200
    assert colour_mask(plain_frame, region_fill, tolerance=20).sum() == 0
    assert np.abs(frame.astype(int) - plain_frame.astype(int)).max(-1).astype(bool).sum() > 500


def test_an_obstacle_between_camera_and_body_covers_it_and_one_beyond_does_not(tmp_path: Path) -> None:
    pose = translated(np.zeros((1, 3)))
    towards_camera = render._Camera.looking_at(
        np.zeros(3), 1.0
    ).eye  # unit vector from the body to the camera
    look_at = np.array([0.0, render.FOLLOW_LOOK_AT_HEIGHT, 0.0])
    limb_pixels = {}
    for name, side in (("plain", None), ("in_front", 2.0), ("beyond", -2.0)):
        obstacles = (
            []
            if side is None
            else [{"type": "sphere", "center": (look_at + side * towards_camera).tolist(), "radius": 0.6}]
        )
        path = tmp_path / f"{name}.gif"
        render.render_animation(pose, path, obstacles=obstacles)
        frame = read_frames(path)[0]
        limb_pixels[name] = sum(
            colour_mask(frame, colour, tolerance=15).sum()
            for chain, colour in render.CHAIN_COLOURS.items()
            if chain != "spine"
        )
    assert limb_pixels["beyond"] > 0.95 * limb_pixels["plain"]
    assert limb_pixels["in_front"] < 0.5 * limb_pixels["plain"]


def test_an_overlay_behind_the_follow_camera_does_not_break_the_frame(tmp_path: Path) -> None:
    path = tmp_path / "behind.gif"
    render.render_animation(
        walk(4, 0.2),
        path,
        obstacles=[{"type": "box", "min": [3.0, 0.0, 3.0], "max": [6.0, 2.0, 6.0]}],  # around the camera
        regions=[[[0.0, 0.0], [8.0, 0.0], [8.0, 8.0]]],
    )
    assert read_frames(path).shape == (4, 480, 480, 3)


def test_geometry_behind_the_camera_is_cut_at_the_near_plane() -> None:
    camera = render._Camera.looking_at(np.zeros(3), 5.0)
    towards_eye = camera.eye / np.linalg.norm(camera.eye)
    # One segment from the look-at point to 2 m behind the camera, one wholly behind it.
    segments = np.array(
        [
            [np.zeros(3), camera.eye + 2.0 * towards_eye],
            [camera.eye + towards_eye, camera.eye + 2.0 * towards_eye],
        ]
    )
    projected = render._project_segments(camera, segments)
    assert projected.shape == (1, 2, 2)
    np.testing.assert_allclose(
        projected[0, 0], [0.0, 0.0], atol=1e-9
    )  # the look-at point is the image centre
    assert np.isfinite(projected).all()
    points = render._project_points(camera, np.stack([np.zeros(3), camera.eye + towards_eye]))
    assert np.isfinite(points[0]).all() and np.isnan(points[1]).all()


def test_torch_tensors_with_grad_are_accepted(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    joints = torch.tensor(walk(3, 0.5), requires_grad=True)
    render.render_animation(joints, tmp_path / "tensor.gif", size=64)
    render.plot_top_view(joints, tmp_path / "tensor.png", targets=torch.full((3, 22, 3), float("nan")))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tensor.gif", "tensor.png"]


# ------------------------------------------------------------------------------------------------------------
# Bad input and failures


BAD_ANIMATION_ARGUMENTS = [
    pytest.param({"joints": np.zeros((5, 21, 3))}, id="21-joints"),
    pytest.param({"joints": np.zeros((22, 3))}, id="one-pose-without-time-axis"),
    pytest.param({"joints": np.zeros((0, 22, 3))}, id="no-frames"),
    pytest.param({"joints": "walk"}, id="not-numbers"),
    pytest.param({"joints": np.where(np.arange(3) == 1, np.nan, walk(3, 1.0))}, id="nan-joints"),
    pytest.param({"joints": walk(3, 1.0) + np.inf}, id="inf-joints"),
    pytest.param({"path": "out.avi"}, id="unknown-suffix"),
    pytest.param({"targets": np.zeros((2, 22, 3))}, id="targets-wrong-length"),
    pytest.param({"targets": np.full((3, 22, 3), np.inf)}, id="inf-targets"),
    pytest.param({"obstacles": [{"type": "cone"}]}, id="unknown-obstacle"),
    pytest.param(
        {"obstacles": [{"type": "sphere", "center": [0, 1, 0], "radius": -1}]}, id="negative-radius"
    ),
    pytest.param({"obstacles": [{"type": "sphere", "center": [0, 1], "radius": 1}]}, id="2d-center"),
    pytest.param({"obstacles": [{"type": "box", "min": [1, 1, 1], "max": [0, 2, 2]}]}, id="inverted-box"),
    pytest.param({"regions": [[[0, 0], [1, 0]]]}, id="two-point-region"),
    pytest.param({"regions": [[[0, 0, 0], [1, 0, 0], [1, 1, 0]]]}, id="3d-region"),
    pytest.param({"camera": "orbit"}, id="unknown-camera"),
    pytest.param({"size": 10}, id="tiny-size"),
    pytest.param({"size": 240.5}, id="fractional-size"),
    pytest.param({"fps": 0}, id="zero-fps"),
]


@pytest.mark.parametrize("overrides", BAD_ANIMATION_ARGUMENTS)
def test_bad_animation_input_raises_input_error_and_writes_nothing(tmp_path: Path, overrides: dict) -> None:
    arguments = {"joints": walk(3, 1.0), "path": "out.mp4", **overrides}
    joints, path = arguments.pop("joints"), tmp_path / arguments.pop("path")
    with pytest.raises(InputError) as raised:
        render.render_animation(joints, path, **arguments)
    assert "\n" not in str(raised.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param({"joints": np.zeros((4, 22, 2))}, id="2d-joints"),
        pytest.param({"path": "top.jpg"}, id="unknown-suffix"),
        pytest.param({"joints_to_plot": ["left_tail"]}, id="unknown-joint"),
        pytest.param({"joints_to_plot": [22]}, id="joint-out-of-range"),
        pytest.param({"targets": np.zeros((4, 22))}, id="targets-wrong-shape"),
    ],
)
def test_bad_top_view_input_raises_input_error_and_writes_nothing(tmp_path: Path, overrides: dict) -> None:
    arguments = {"joints": walk(4, 1.0), "path": "top.png", **overrides}
    joints, path = arguments.pop("joints"), tmp_path / arguments.pop("path")
    with pytest.raises(InputError):
        render.plot_top_view(joints, path, **arguments)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", render.ANIMATION_SUFFIXES)
def test_a_failure_while_rendering_leaves_no_partial_file_and_keeps_an_old_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str
) -> None:
    def failing_frames(joints: np.ndarray, **kwargs: object) -> Iterator[np.ndarray]:
        for _ in range(3):
            yield np.full((kwargs["size"], kwargs["size"], 4), 255, dtype=np.uint8)
        raise RuntimeError("renderer crashed")

    path = tmp_path / f"clip{suffix}"
    path.write_bytes(b"the previous clip")
    monkeypatch.setattr(render, "_animation_frames", failing_frames)
    with pytest.raises(RuntimeError, match="renderer crashed"):
        render.render_animation(walk(5, 1.0), path, size=64)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    assert path.read_bytes() == b"the previous clip"


# ------------------------------------------------------------------------------------------------------------
# The top view


def test_top_view_png_shows_targeted_joints_by_default(tmp_path: Path) -> None:
    motion = walk(20, 2.0)
    targets = np.full_like(motion, np.nan)
    targets[::5, skeleton.RIGHT_WRIST] = motion[::5, skeleton.RIGHT_WRIST]
    with_targets, without = tmp_path / "with.png", tmp_path / "without.png"
    assert render.plot_top_view(motion, with_targets, targets=targets, title="walk") == with_targets
    render.plot_top_view(motion, without)
    image, plain = iio.imread(with_targets)[..., :3], iio.imread(without)[..., :3]
    assert image.shape == (800, 800, 3)
    second_joint_colour = render.TRAJECTORY_COLOURS[1]  # the pelvis has the first
    assert colour_mask(image, second_joint_colour).sum() > 100
    assert colour_mask(plain, second_joint_colour).sum() == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["with.png", "without.png"]


def test_top_view_is_seen_from_above_so_plus_x_is_on_the_left(tmp_path: Path) -> None:
    offsets = np.zeros((10, 3))
    offsets[:, 0] = 2.0
    offsets[:, 2] = np.linspace(-1.0, 1.0, 10)
    floor_square = [[[-3.0, -3.0], [3.0, -3.0], [3.0, 3.0], [-3.0, 3.0]]]  # frames the plot around x = 0
    path = tmp_path / "top.png"
    render.plot_top_view(translated(offsets), path, joints_to_plot=["pelvis"], regions=floor_square)
    image = iio.imread(path)[..., :3]
    pelvis = colour_mask(image, render.TRAJECTORY_COLOURS[0])
    pelvis[:, : image.shape[1] // 10] = False  # leave out the axis labels' column
    pelvis[: image.shape[0] // 10] = False  # and the legend's corner rows
    assert centroid(pelvis)[1] < image.shape[1] / 2


# ------------------------------------------------------------------------------------------------------------
# Frames drawn where the camera projects


def projected_pixels(path: render._CameraPath, frame: int, points: np.ndarray, size: int) -> np.ndarray:
    """(N, 3) world points -> (N, 2) (row, column) positions in that frame, (0, 0) its top-left corner."""
    image_plane = path.cameras[frame].project(points)[0]  # (N, 2), x right, y up
    (x0, x1), (y0, y1) = path.x_limits, path.y_limits
    columns = (image_plane[:, 0] - x0) / (x1 - x0) * size
    rows = (y1 - image_plane[:, 1]) / (y1 - y0) * size
    return np.stack([rows, columns], -1)


def distance_to_polyline(pixels: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(N,) distances from (N, 2) pixel positions to the nearest point of an (M, 2) polyline."""
    start, end = polyline[:-1], polyline[1:]  # (M - 1, 2)
    direction = end - start
    t = ((pixels[:, None] - start) * direction).sum(-1) / np.maximum((direction**2).sum(-1), 1e-12)
    nearest = start + np.clip(t, 0.0, 1.0)[..., None] * direction  # (N, M - 1, 2)
    return np.linalg.norm(pixels[:, None] - nearest, axis=-1).min(1)


@pytest.mark.parametrize("camera", render.CAMERA_MODES)
def test_mp4_frames_show_the_spine_where_the_camera_projects_it(tmp_path: Path, camera: str) -> None:
    motion = walk(10, 1.5)
    motion[:, skeleton.SPINE_CHAIN[1:]] += [0.3, 0.0, 0.0]  # a leaning spine: a mirrored picture would differ
    path = tmp_path / "walk.mp4"
    render.render_animation(motion, path, camera=camera, trail=False)
    frames = read_frames(path)
    size = frames.shape[1]
    camera_path = render._camera_path(motion, np.zeros((0, 3)), camera, skeleton.FPS)
    for frame in (0, 9):
        spine = projected_pixels(camera_path, frame, motion[frame, list(skeleton.SPINE_CHAIN)], size)
        grey = colour_mask(frames[frame], render.CHAIN_COLOURS["spine"], tolerance=40)
        grey[int(0.9 * size) :] = False  # the clock, in the same grey
        rows, columns = np.nonzero(grey)
        pixels = np.stack([rows, columns], -1) + 0.5  # pixel centres
        assert len(pixels) > 100
        # Every pixel of the spine's colour lies on the projected chain (bones 4 px wide, joint discs 5.6 px)
        # or on the head's disc (14 px) ...
        on_chain = distance_to_polyline(pixels, spine) < 3.5
        on_head = np.linalg.norm(pixels - spine[-1], axis=-1) < 8.0
        assert (~on_chain & ~on_head).sum() <= 2
        # ... and the bone from the pelvis to the first spine joint is drawn: pixels near its middle and ends.
        for point in (spine[0], (spine[0] + spine[1]) / 2, spine[1]):
            assert (np.linalg.norm(pixels - point, axis=-1) < 3.0).sum() >= 10


def test_a_target_is_ringed_in_its_colour_where_the_camera_projects_it(tmp_path: Path) -> None:
    motion = walk(6, 0.5)
    targets = np.full_like(motion, np.nan)
    targets[3, skeleton.LEFT_WRIST] = motion[3, skeleton.LEFT_WRIST] + [0.4, 0.3, 0.0]
    path = tmp_path / "target.mp4"
    render.render_animation(motion, path, targets=targets, trail=False)
    frames = read_frames(path)
    size = frames.shape[1]
    camera_path = render._camera_path(motion, targets[3, [skeleton.LEFT_WRIST]], "follow", skeleton.FPS)
    target = projected_pixels(camera_path, 3, targets[3, [skeleton.LEFT_WRIST]], size)[0]
    rows, columns = np.mgrid[:size, :size] + 0.5
    distance = np.hypot(rows - target[0], columns - target[1])
    ring = distance < 12.0  # the ring is 14 px across at 480 px, its line 2 px wide
    purple = [colour_mask(frame, render.TARGET_COLOUR, tolerance=50) for frame in frames]
    assert (purple[3] & ring).sum() > 30  # the current target's ring ...
    np.testing.assert_allclose(centroid(purple[3] & ring), target, atol=1.5)  # ... centred on its projection
    assert (purple[2] & ring).sum() < 3  # a frame later or earlier only the faint dot is there
    assert (purple[4] & ring).sum() < 3


@pytest.mark.parametrize(
    ("center", "side"),
    [((2.0, 0.0), "left"), ((-2.0, 0.0), "right"), ((0.0, 2.0), "top"), ((0.0, -2.0), "bottom")],
)
def test_top_view_is_seen_from_above_at_equal_scale(tmp_path: Path, center: tuple, side: str) -> None:
    # Seen from above, +x is on the left and +z up the page; a round region stays round, not an ellipse.
    path = tmp_path / "top.png"
    angle = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
    circle = np.array(center) + 0.5 * np.stack([np.cos(angle), np.sin(angle)], -1)
    render.plot_top_view(walk(10, 0.2), path, joints_to_plot=["pelvis"], regions=[circle.tolist()])
    image = iio.imread(path)[..., :3]
    rows, columns = np.nonzero(colour_mask(image, on_white(render.REGION_COLOUR, 0.25), tolerance=8))
    assert len(rows) > 500
    middle = image.shape[0] / 2
    assert {"left": columns.mean() < middle, "right": columns.mean() > middle}.get(side, True)
    assert {"top": rows.mean() < middle, "bottom": rows.mean() > middle}.get(side, True)
    width, height = np.ptp(columns) + 1, np.ptp(rows) + 1
    assert abs(width - height) <= 2


def test_top_view_pdf_is_a_pdf_of_the_same_picture(tmp_path: Path) -> None:
    path = render.plot_top_view(walk(10, 1.0), tmp_path / "top.pdf", title="walk")
    assert path.read_bytes().startswith(b"%PDF")
