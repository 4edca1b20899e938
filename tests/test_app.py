"""Tests of the maskcontrol.apps.web package without a browser: the pure functions (canvas pixels <-> metres,
points -> ControlSignal, limits) and the app's generate function on the tiny model (files written, gr.Error on
bad input)."""

from __future__ import annotations

import json
from pathlib import Path

import gradio as gr
import numpy as np
import pytest

from maskcontrol.apps.web import build_app, create_app
from maskcontrol.apps.web.app import MaskControlApp
from maskcontrol.apps.web.canvas import CanvasGeometry, click_to_point, draw_canvas
from maskcontrol.apps.web.limits import (
    DEFAULT_LENGTH,
    DEFAULT_MAX_QUEUE,
    MAX_POINTS,
    MAX_TARGETS,
    MAX_TEXT_CHARS,
    MAX_UPLOAD_BYTES,
    check_schedule,
    check_seed,
    check_target_count,
    check_text,
    parse_length,
    safe_length,
    upload_path,
)
from maskcontrol.apps.web.points import (
    COLUMNS,
    CanvasPoint,
    assign_frames,
    even_frames,
    parse_points,
    points_to_control,
)
from maskcontrol.apps.web.presets import HSI_LABELS, NO_PRESET, Preset, discover_presets
from maskcontrol.apps.web.results import errors_table
from maskcontrol.apps.web.scene import merge_controls
from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal
from maskcontrol.motion import skeleton as sk

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
GEOMETRY = CanvasGeometry()


# ---------------------------------------------------------------------------------- canvas mapping


def test_geometry_corners_and_origin():
    assert GEOMETRY.scale == pytest.approx(50.0)  # 500 px for 10 m
    assert GEOMETRY.to_metres(0, 0) == pytest.approx((5.0, 8.0))  # top-left: +x (left), far forward
    assert GEOMETRY.to_metres(500, 500) == pytest.approx((-5.0, -2.0))
    assert GEOMETRY.to_pixels(0.0, 0.0) == pytest.approx((250.0, 400.0))  # the start
    assert GEOMETRY.to_pixels(1.0, 0.0)[0] < 250  # +x is drawn to the left, as in plot_top_view
    assert GEOMETRY.to_pixels(0.0, 1.0)[1] < 400  # +z is drawn up


@pytest.mark.parametrize("x, z", [(0.0, 0.0), (1.25, 3.5), (-4.2, -1.9), (4.99, 7.99)])
def test_geometry_round_trip(x, z):
    assert GEOMETRY.to_metres(*GEOMETRY.to_pixels(x, z)) == pytest.approx((x, z))
    assert GEOMETRY.contains(x, z)


def test_geometry_must_be_square():
    with pytest.raises(ValueError):
        CanvasGeometry(x_range=(-5, 5), z_range=(0, 5))


def test_click_to_point_rounds_to_cm_and_checks_bounds():
    assert click_to_point([250, 400], GEOMETRY) == (0.0, 0.0)
    assert click_to_point([225, 300], GEOMETRY) == (0.5, 2.0)
    assert click_to_point((251, 399), GEOMETRY) == (-0.02, 0.02)
    for bad in ([600, 10], [-1, 10], None, [1]):
        with pytest.raises(InputError):
            click_to_point(bad, GEOMETRY)


# ------------------------------------------------------------------------------------ points table


def test_parse_points_accepts_table_values():
    rows = [
        ["pelvis", "0.5", 1, "0.9", ""],
        [None, None, None, None, None],
        ["right_wrist", 0, 0.3, 1.2, 10.0],
    ]
    points = parse_points(rows)
    assert points == [CanvasPoint(0, 0.5, 1.0, 0.9, None), CanvasPoint(sk.RIGHT_WRIST, 0.0, 0.3, 1.2, 10)]
    assert parse_points({"headers": COLUMNS, "data": rows}) == points
    assert parse_points(None) == [] and parse_points([]) == []
    import pandas  # a dependency of gradio

    assert parse_points(pandas.DataFrame(rows, columns=COLUMNS).dropna(how="all")) == points


@pytest.mark.parametrize(
    "row, message",
    [
        (["nose", 0, 0, 1, ""], "unknown joint"),
        (["pelvis", "abc", 0, 1, ""], "x must be a number"),
        (["pelvis", 0, float("inf"), 1, ""], "finite"),
        (["pelvis", 0, 0, 5.0, ""], "height"),
        (["pelvis", 0, 0, 1, 2.5], "whole number"),
        (["pelvis", 500, 0, 1, ""], "100 m"),
    ],
)
def test_parse_points_errors(row, message):
    with pytest.raises(InputError, match=message):
        parse_points([row])


def test_parse_points_caps_the_number_of_points():
    with pytest.raises(InputError, match=f"at most {MAX_POINTS}"):
        parse_points([["pelvis", 0, i * 0.01, 0.9, ""] for i in range(MAX_POINTS + 1)])


def test_even_frames():
    assert even_frames(0, 120) == []
    assert even_frames(1, 120) == [119]  # one keyframe: get there by the end
    assert even_frames(3, 120) == [0, 60, 119]
    assert even_frames(5, 40) == [0, 10, 20, 29, 39]


def test_assign_frames_per_joint():
    points = [CanvasPoint(0, 0, 0, 0.9), CanvasPoint(21, 0, 0, 1.2), CanvasPoint(0, 1, 1, 0.9)]
    assert [p.frame for p in assign_frames(points, 100)] == [0, 99, 99]


# ------------------------------------------------------------------------------- points -> control


def test_keyframes_spread_evenly():
    points = parse_points(
        [["pelvis", 0.0, 1.0, 0.9, ""], ["pelvis", 0.5, 2.0, 0.95, ""], ["right_wrist", 0.2, 0.4, 1.3, ""]]
    )
    signal = points_to_control(points, 60)
    assert isinstance(signal, ControlSignal) and signal.length == 60 and signal.num_targets == 3
    np.testing.assert_allclose(signal.targets[0, sk.PELVIS], [0.0, 0.9, 1.0])  # [x, height, z]
    np.testing.assert_allclose(signal.targets[59, sk.PELVIS], [0.5, 0.95, 2.0])
    np.testing.assert_allclose(signal.targets[59, sk.RIGHT_WRIST], [0.2, 1.3, 0.4])
    assert signal.controlled_joints() == [sk.PELVIS, sk.RIGHT_WRIST]
    assert points_to_control([], 60) is None


def test_keyframes_from_table():
    points = parse_points([["head", 0, 1, 1.5, 10], ["head", 0, 2, 1.0, 30]])
    signal = points_to_control(points, 60, frame_mode="from table")
    assert np.flatnonzero(signal.mask[:, sk.HEAD]).tolist() == [10, 30]
    with pytest.raises(InputError, match="has no frame"):
        points_to_control(parse_points([["head", 0, 1, 1.5, ""]]), 60, frame_mode="from table")
    with pytest.raises(InputError, match="outside the motion"):
        points_to_control(parse_points([["head", 0, 1, 1.5, 60]]), 60, frame_mode="from table")
    with pytest.raises(InputError, match="two points on frame 5"):
        points_to_control(
            parse_points([["head", 0, 1, 1.5, 5], ["head", 0, 2, 1.5, 5]]), 60, frame_mode="from table"
        )


def test_path_spread_evenly_by_arc_length():
    # An L-shaped path: 1 m forward, then 1 m to the left (+x): 2 m in all over 41 frames, 5 cm per frame.
    points = parse_points([["pelvis", 0, 0, 0.9, ""], ["pelvis", 0, 1, 0.9, ""], ["pelvis", 1, 1, 0.9, ""]])
    signal = points_to_control(points, 41, mode="path")
    assert signal.mask[:, sk.PELVIS].all() and signal.num_targets == 41
    path = signal.targets[:, sk.PELVIS]
    np.testing.assert_allclose(path[0], [0, 0.9, 0], atol=1e-6)
    np.testing.assert_allclose(path[20], [0, 0.9, 1], atol=1e-6)  # the corner, halfway along
    np.testing.assert_allclose(path[40], [1, 0.9, 1], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), 0.05, atol=1e-6)


def test_path_interpolates_heights_and_single_point_holds():
    points = parse_points([["head", 0, 0, 1.6, ""], ["head", 0, 2, 1.0, ""]])
    heights = points_to_control(points, 40, mode="path").targets[:, sk.HEAD, 1]
    np.testing.assert_allclose(heights[[0, -1]], [1.6, 1.0], atol=1e-6)
    assert np.all(np.diff(heights) < 0)
    held = points_to_control(parse_points([["left_foot", 0.2, 0.5, 0.05, ""]]), 40, mode="path")
    np.testing.assert_allclose(held.targets[:, sk.LEFT_FOOT], np.tile([0.2, 0.05, 0.5], (40, 1)), atol=1e-6)


def test_path_from_table_is_timed():
    points = parse_points([["pelvis", 0, 0, 0.9, 10], ["pelvis", 0, 2, 0.9, 30]])
    signal = points_to_control(points, 60, mode="path", frame_mode="from table")
    assert np.flatnonzero(signal.mask[:, sk.PELVIS]).tolist() == list(range(10, 31))
    assert signal.targets[20, sk.PELVIS, 2] == pytest.approx(1.0)
    with pytest.raises(InputError, match="must increase"):
        points_to_control(
            parse_points([["pelvis", 0, 0, 0.9, 30], ["pelvis", 0, 2, 0.9, 10]]),
            60,
            mode="path",
            frame_mode="from table",
        )


def test_points_to_control_checks_modes():
    points = parse_points([["pelvis", 0, 0, 0.9, ""]])
    with pytest.raises(InputError):
        points_to_control(points, 60, mode="spline")
    with pytest.raises(InputError):
        points_to_control(points, 60, frame_mode="random")


def test_merge_controls_later_wins():
    a = points_to_control(
        parse_points([["pelvis", 0, 1, 0.9, 5], ["head", 0, 1, 1.5, 5]]), 40, frame_mode="from table"
    )
    b = points_to_control(parse_points([["pelvis", 1, 1, 0.9, 5]]), 40, frame_mode="from table")
    merged = merge_controls(a, None, b)
    assert merged.num_targets == 2
    np.testing.assert_allclose(merged.targets[5, sk.PELVIS], [1, 0.9, 1])
    assert merge_controls(None, None) is None
    with pytest.raises(InputError):
        merge_controls(a, ControlSignal.empty(60))


def test_target_count_cap():
    dense = np.zeros((196, 22, 3))
    with pytest.raises(InputError, match=f"at most {MAX_TARGETS}"):
        check_target_count(ControlSignal.from_dense(dense))
    check_target_count(None)


# ------------------------------------------------------------------------------------ other limits


def test_parse_length():
    assert parse_length(120) == 120
    assert parse_length("61") == 60  # rounded down to the tokenizer's multiple of 4
    assert parse_length(3, "seconds") == 60
    assert parse_length(9.8, "seconds") == 196
    for value, unit in (
        (39, "frames"),
        (197, "frames"),
        (10, "seconds"),
        (1.5, "seconds"),
        ("", "frames"),
        (60.5, "frames"),
        ("many", "frames"),
        (60, "minutes"),
        (float("nan"), "frames"),
    ):
        with pytest.raises(InputError):
            parse_length(value, unit)
    assert safe_length("oops") == DEFAULT_LENGTH


def test_check_text_seed_schedule():
    assert check_text("  a person   walks ") == "a person walks"
    for bad in ("", "   ", None, "x" * (MAX_TEXT_CHARS + 1)):
        with pytest.raises(InputError):
            check_text(bad)
    assert check_seed(None) == 0 and check_seed(7.0) == 7
    for bad in (-1, 1.5, 2**40, "x"):
        with pytest.raises(InputError):
            check_seed(bad)
    assert check_schedule("fast") == "fast" and check_schedule("none") == "none"
    with pytest.raises(InputError, match="fast, accurate, none"):
        check_schedule("paper")
    assert check_schedule("paper", allow_paper=True) == "paper"


def test_upload_path(tmp_path):
    good = tmp_path / "c.json"
    good.write_text("{}")
    assert upload_path(str(good), (".json",), "control") == good
    assert upload_path([str(good)], (".json",), "control") == good
    assert upload_path(None, (".json",), "control") is None
    with pytest.raises(InputError, match="must be .npy, got c.json"):
        upload_path(str(good), (".npy",), "control")
    with pytest.raises(InputError, match="missing"):
        upload_path(str(tmp_path / "gone.json"), (".json",), "control")
    big = tmp_path / "big.json"
    with open(big, "wb") as f:
        f.truncate(MAX_UPLOAD_BYTES + 1)
    with pytest.raises(InputError, match="at most"):
        upload_path(str(big), (".json",), "control")


def test_errors_table():
    report = {
        "targets": 3,
        "mean_cm": 2.0,
        "max_cm": 5.0,
        "over_50cm": 0.0,
        "per_joint": {
            "pelvis": {"targets": 2, "mean_cm": 1.0, "max_cm": 2.0, "over_50cm": 0.0, "over_20cm": 0.5},
            "head": {"targets": 1, "mean_cm": 4.0, "max_cm": 5.0, "over_50cm": 0.0, "over_20cm": 0.0},
        },
    }
    rows = errors_table(report)
    assert [r[0] for r in rows] == ["pelvis", "head", "all"]
    assert rows[-1] == ["all", 3, 2.0, 5.0, pytest.approx(1 / 3, abs=1e-4), 0.0]
    assert errors_table({}) == []


def test_discover_presets_refuses_python_objectives(tmp_path):
    (tmp_path / "objectives").mkdir()
    (tmp_path / "ok.json").write_text(
        json.dumps(
            {
                "text": "reach",
                "length": 80,
                "targets": [{"joint": "right_wrist", "frame": 40, "position": [0, 1.2, 0.4]}],
            }
        )
    )
    (tmp_path / "broken.json").write_text("{")
    (tmp_path / "objectives" / "user_code.json").write_text(
        json.dumps({"objectives": [{"type": "python", "function": "os:getcwd"}]})
    )
    (tmp_path / "objectives" / "low.json").write_text(
        json.dumps({"objectives": [{"type": "height_limit", "joints": "head", "max_height": 1.0}]})
    )
    presets = discover_presets(tmp_path)
    assert set(HSI_LABELS.values()) <= set(presets)
    assert presets["example control: ok"] == Preset(
        "example control: ok", "control", str(tmp_path / "ok.json"), "reach", 80
    )
    assert "example objective: low" in presets
    assert not any("user_code" in label or "broken" in label for label in presets)


def test_bundled_examples_are_presets():
    presets = discover_presets(EXAMPLES)
    assert "example control: zigzag_wave" in presets
    assert "example objective: obstacle_course" in presets


def test_draw_canvas_marks_points():
    points = [CanvasPoint(0, 1.0, 2.0, 0.9, 0), CanvasPoint(0, -1.0, 4.0, 0.9, 10)]
    image = draw_canvas(
        points,
        mode="path",
        obstacles=[{"type": "sphere", "center": [2, 1, 5], "radius": 0.5}],
        regions=[[[-1, -1], [1, -1], [1, 1], [-1, 1]]],
        background_targets=np.zeros((4, 22, 3)),
    )
    assert image.shape == (500, 500, 3) and image.dtype == np.uint8
    u, v = (int(round(c)) for c in GEOMETRY.to_pixels(1.0, 2.0))
    np.testing.assert_array_equal(image[v, u], [0x1F, 0x77, 0xB4])  # the first joint's colour
    u, v = (int(round(c)) for c in GEOMETRY.to_pixels(2.0, 5.0))
    np.testing.assert_array_equal(image[v, u], [0xD9, 0xD9, 0xD9])  # inside the obstacle's footprint


# --------------------------------------------------------------------------------- the app on tiny


@pytest.fixture(scope="module")
def tiny_app(tiny_model_dir, tmp_path_factory):
    from maskcontrol.generation.pipeline import MaskControlPipeline

    pipe = MaskControlPipeline.from_pretrained(tiny_model_dir)
    return MaskControlApp(
        pipe,
        model_label="tiny",
        examples_dir=EXAMPLES,
        video=False,
        work_dir=tmp_path_factory.mktemp("app_work"),
    )


def test_add_point_and_heights(tiny_app):
    rows = tiny_app.add_point([], "pelvis", None, 60, "frames", "spread evenly", [250, 350])
    rows = tiny_app.add_point(rows, "pelvis", 0.8, 60, "frames", "spread evenly", [225, 300])
    assert rows == [["pelvis", 0.0, 1.0, 0.92, 0], ["pelvis", 0.5, 2.0, 0.8, 59]]
    assert tiny_app.set_heights(rows, "pelvis", 1.0)[0][3] == 1.0
    assert tiny_app.refresh_frames(rows, 3, "seconds", "from table") == rows
    with pytest.raises(InputError):
        tiny_app.add_point(rows, "nose", None, 60, "frames", "spread evenly", [1, 1])
    image = tiny_app.canvas_image(rows, "path", NO_PRESET, None, None, 60, "frames")
    assert image.shape == (500, 500, 3)
    assert tiny_app.canvas_image([["junk"]], "path", "example objective: obstacle_course").shape == (
        500,
        500,
        3,
    )


def test_generate_from_canvas_writes_files(tiny_app, tiny_model_dir):
    app = MaskControlApp(
        tiny_app.pipe, model_label="tiny", examples_dir=None, video=True, work_dir=tiny_app.work_dir
    )
    rows = [
        ["pelvis", 0.0, 0.0, 0.92, ""],
        ["pelvis", 0.3, 1.0, 0.92, ""],
        ["right_wrist", 0.2, 0.5, 1.2, ""],
    ]
    result = app.generate("a person walks forward", 48, "frames", 3, "fast", NO_PRESET, points=rows)
    folder = result.folder
    for name in (
        "joints.npy",
        "features.npy",
        "motion.bvh",
        "motion.mp4",
        "top_view.png",
        "report.json",
        "control.json",
    ):
        assert (folder / name).is_file() and (folder / name).stat().st_size > 0, name
    assert result.video == str(folder / "motion.mp4") and result.top_view == str(folder / "top_view.png")
    assert [Path(f).name for f in result.files] == [
        "motion.bvh", "motion.glb", "motion.npz", "joints.npy", "report.json", "control.json",
    ]  # fmt: skip
    assert result.preview == str(folder / "motion.glb")
    assert np.load(folder / "joints.npy").shape == (48, 22, 3)
    report = json.loads((folder / "report.json").read_text())
    assert report["text"] == "a person walks forward" and report["length"] == 48 and report["seed"] == 3
    assert set(report["control_error"]["per_joint"]) == {"pelvis", "right_wrist"}
    assert [r[0] for r in result.errors] == ["pelvis", "right_wrist", "all"]
    assert result.errors[-1][1] == 3
    control = json.loads((folder / "control.json").read_text())
    assert control["length"] == 48 and len(control["targets"]) == 3
    assert "48 frames" in result.status and "3 targets" in result.status
    assert (folder / "motion.bvh").read_text().startswith("HIERARCHY")


def test_generate_with_presets_and_uploads(tiny_app, tmp_path):
    hsi = tiny_app.generate("a person walks", 3, "seconds", 0, "none", HSI_LABELS["barrier"])
    report = json.loads((hsi.folder / "report.json").read_text())
    assert report["length"] == 60 and "objective_loss" in report and "hsi_constraint_error" in report
    assert hsi.errors == [] and "HSI constraint error" in hsi.status
    example = tiny_app.generate(
        "a person reaches", 120, "frames", 0, "none", "example control: hand_keyframe"
    )
    assert [r[0] for r in example.errors] == ["right_wrist", "all"]
    dense = np.full((60, 22, 3), np.nan)
    dense[30, sk.HEAD] = [0.0, 1.5, 0.5]
    np.save(tmp_path / "head.npy", dense)
    objective = tmp_path / "objective.json"
    objective.write_text(
        json.dumps({"objectives": [{"type": "stay_in_region", "half_size": 1.0, "joints": "all"}]})
    )
    uploaded = tiny_app.generate(
        "a person walks",
        60,
        "frames",
        0,
        "none",
        NO_PRESET,
        control_file=str(tmp_path / "head.npy"),
        objective_file=str(objective),
        points=[["pelvis", 0, 1, 0.9, ""]],
    )
    report = json.loads((uploaded.folder / "report.json").read_text())
    assert set(report["control_error"]["per_joint"]) == {"head", "pelvis"}
    assert report["sources"] == ["uploaded control", "uploaded objective", "canvas (keyframes)"]


def test_generate_timeline_preset(tiny_app):
    result = tiny_app.generate("", 60, "frames", 0, "none", "example timeline: timeline_walk_wave")
    assert [Path(f).name for f in result.files][-1] == "timeline.json"
    assert json.loads((result.folder / "report.json").read_text())["kind"] == "timeline"


def _bad_inputs(tmp_path: Path) -> list[tuple[dict, str]]:
    python_objective = tmp_path / "python.json"
    python_objective.write_text(json.dumps({"objectives": [{"type": "python", "function": "os:getcwd"}]}))
    late = tmp_path / "late.json"
    late.write_text(
        json.dumps({"length": 196, "targets": [{"joint": "pelvis", "frame": 150, "position": [0, 0.9, 1]}]})
    )
    not_json = tmp_path / "bad.json"
    not_json.write_text("{nope")
    wrong = tmp_path / "control.txt"
    wrong.write_text("1 2 3")
    return [
        ({"text": ""}, "enter a text prompt"),
        ({"text": "x" * 301}, "at most 300 characters"),
        ({"length": 30}, "40..196 frames"),
        ({"length": 12, "unit": "seconds"}, "40..196 frames"),
        ({"schedule": "paper"}, "schedule must be one of fast, accurate, none"),
        ({"seed": -3}, "seed"),
        ({"preset": "nope"}, "unknown preset"),
        ({"points": [["pelvis", 0, 0, 9.0, ""]]}, "height"),
        ({"points": [["pelvis", 0, 0, 0.9, 99]], "frame_mode": "from table"}, "outside the motion"),
        ({"objective_file": str(python_objective)}, "python"),
        ({"control_file": str(late)}, "outside the motion"),
        ({"control_file": str(not_json)}, "not valid JSON"),
        ({"control_file": str(wrong)}, "must be .json or .npy"),
    ]


def test_bad_inputs_raise_one_line_gr_errors(tiny_app, tmp_path):
    before = set(tiny_app.work_dir.iterdir())
    for change, message in _bad_inputs(tmp_path):
        kwargs = {"text": "a person walks", "length": 60, "unit": "frames", "schedule": "none", **change}
        with pytest.raises(gr.Error) as info:
            tiny_app.generate(**kwargs)
        text = info.value.message
        assert message in text, (change, text)
        assert "\n" not in text and "Traceback" not in text and len(text) <= 300
    assert set(tiny_app.work_dir.iterdir()) == before  # bad input writes nothing


def test_internal_error_is_one_line_and_the_next_request_works(tiny_app):
    class Broken:
        control_branch = None

        def __call__(self, *args, **kwargs):
            raise RuntimeError("boom\nwith a second line")

    broken = MaskControlApp(Broken(), examples_dir=None, video=False, work_dir=tiny_app.work_dir)
    with pytest.raises(gr.Error) as info:
        broken.generate("a person walks", 60, schedule="none")
    assert info.value.message == "generation failed (RuntimeError); the server log has the details"
    with pytest.raises(gr.Error):
        tiny_app.generate("", 60)
    ok = tiny_app.generate("a person walks", 60, schedule="none")
    assert Path(ok.files[0]).is_file()


def test_build_blocks_with_a_queue(tiny_app):
    demo = build_app(tiny_app)
    assert demo._queue.max_size == DEFAULT_MAX_QUEUE
    assert demo._queue.default_concurrency_limit == 1
    names = [getattr(fn, "api_name", None) for fn in demo.fns.values()]
    assert "generate" in names


def test_cli_has_the_app_command():
    from maskcontrol.apps.cli import build_parser, cmd_app

    args = build_parser().parse_args(["app", "--model", "m", "--port", "0", "--max-queue", "4"])
    assert (
        args.handler is cmd_app and args.host == "127.0.0.1" and args.max_queue == 4 and not args.allow_paper
    )
    with pytest.raises(InputError, match="max-queue"):
        create_app("unused", max_queue=0)
