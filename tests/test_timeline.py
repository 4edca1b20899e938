"""Body-part timelines, window chaining for long motions, and body-part editing."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from maskcontrol.errors import InputError
from maskcontrol.generation import timeline as tl
from maskcontrol.generation.pipeline import MotionOutput
from maskcontrol.motion import skeleton as sk

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def entry(text="a person walks", part="lower_body", start=0.0, end=4.0):
    return {"text": text, "part": part, "start": start, "end": end}


def spec_of(*entries, length_seconds=8.0):
    return {"length_seconds": length_seconds, "entries": list(entries)}


def frames_spec(length, *entries):
    """A timeline spec `length` frames long."""
    return {"length": length, "entries": list(entries)}


def kept_mask(frames, part, start, end):
    """(frames, 22): True but on the joints of `part` over frames [start, end), which an entry frees."""
    kept = np.ones((frames, 22), bool)
    kept[start:end, list(part)] = False
    return kept


def kept_drift(new, old, part, start, end):
    """How far (m) `new` lies from `old` at each (frame, joint) of `kept_mask`, flattened."""
    return np.linalg.norm(new - old, axis=-1)[kept_mask(len(new), part, start, end)]


# ------------------------------------------------------------------------------------------------- spec


def test_spec_in_seconds_and_frames():
    spec = tl.parse_timeline(
        spec_of(
            entry(end=8.0),
            entry("waves", "right_arm", 2.0, 5.0),
            entry("raises arms", ["left_arm", "right_arm"], 6.0, 8.0),
        )
    )
    assert spec.length == 160
    walk, wave, raise_ = spec.entries
    assert (walk.start, walk.end, walk.joints) == (0, 160, tuple(sorted(sk.LOWER_BODY)))
    assert (wave.start, wave.end, wave.joints) == (40, 100, tuple(sorted(sk.RIGHT_ARM)))
    assert raise_.part == "left_arm+right_arm" and set(raise_.joints) == set(sk.LEFT_ARM + sk.RIGHT_ARM)
    frames = tl.parse_timeline(
        {"length": 150, "entries": [entry(start=0, end=150), entry("w", "right_arm", 10, 50)]}
    )
    assert frames.length == 150 and frames.entries[1].start == 10 and frames.entries[1].end == 50
    assert tl.parse_part("left_arm+right_arm") == ("left_arm+right_arm", raise_.joints)
    assert tl.parse_part(["right_arm", "Left-Arm"]) == ("right_arm+left_arm", raise_.joints)


def test_nested_parts_may_overlap_and_order_is_coarse_to_fine():
    spec = tl.parse_timeline(
        spec_of(
            entry("waves", "right_arm", 1, 3),
            entry("kicks", "right_leg", 2, 4),
            entry(end=8.0),
            entry("jumps", "whole_body", 4, 6),
        )
    )
    order = [e.text for e in tl.processing_order(spec.entries)]
    assert order == ["jumps", "a person walks", "waves", "kicks"]  # pelvis first, larger first, then by start
    assert tl.freed_joints(sk.LOWER_BODY) == sk.ALL_JOINTS  # the pelvis carries everything
    assert tl.freed_joints(sk.RIGHT_ARM) == tuple(sorted(sk.RIGHT_ARM))
    assert tl.freed_joints(sk.SPINE_HEAD) == tuple(sorted(sk.UPPER_BODY))
    assert tl.freed_joints(sk.LOWER_BODY, "part") == tuple(sorted(sk.LOWER_BODY))


def test_example_specs_parse():
    walk_wave = tl.load_timeline(EXAMPLES / "timeline_walk_wave.json")
    assert walk_wave.length == 160 and [e.part for e in walk_wave.entries] == [
        "lower_body",
        "right_arm",
        "left_arm+right_arm",
    ]
    long = tl.load_timeline(EXAMPLES / "timeline_30s.json")
    assert long.length == 600 and len(tl.plan_windows(long.length)) > 1


TOO_MANY = [entry("w", "right_arm", i * 0.2, i * 0.2 + 0.2) for i in range(tl.MAX_ENTRIES + 1)]


@pytest.mark.parametrize(
    "spec, message",
    [
        ([], "must be a JSON object"),
        ({**spec_of(entry()), "colour": 1}, "unknown timeline field"),
        ({"entries": [entry()]}, "exactly one of"),
        ({**spec_of(entry()), "length": 160}, "exactly one of"),
        (spec_of(entry(), length_seconds=float("nan")), "finite"),
        (spec_of(entry(), length_seconds=float("inf")), "finite"),
        (spec_of(entry(), length_seconds="8"), "must be a number"),
        (spec_of(entry(end=1.0), length_seconds=1.0), "outside 2..60 s"),
        (spec_of(entry(), length_seconds=61.0), "outside 2..60 s"),
        ({"length": 100.5, "entries": [entry(start=0, end=50)]}, "integer number of frames"),
        ({"length": 1201, "entries": [entry(start=0, end=50)]}, "outside 40..1200 frames"),
        ({"length_seconds": 8.0}, "'entries' must be a list"),
        (spec_of(), "at least one entry"),
        (spec_of(*TOO_MANY, length_seconds=10.0), f"at most {tl.MAX_ENTRIES} entries"),
        (spec_of("walk"), "entries[0] must be an object"),
        (spec_of({**entry(), "speed": 2}), "entries[0] has unknown field"),
        (spec_of({"part": "lower_body", "start": 0, "end": 1}), "entries[0] needs a 'text'"),
        (spec_of({"text": "walks", "start": 0, "end": 1}), "entries[0] needs a 'part'"),
        (spec_of(entry(text="   ")), "entries[0].text must be a non-empty string"),
        (spec_of(entry(text=7)), "entries[0].text must be a non-empty string"),
        (spec_of(entry(part="arms")), "unknown body part 'arms'"),
        (spec_of(entry(part=[])), "non-empty list"),
        (spec_of(entry(part=3)), "body part name"),
        (spec_of(entry(start=-1.0)), "entries[0].start must be >= 0"),
        (spec_of(entry(start=3.0, end=2.0)), "entries[0] ends (2) before it starts (3)"),
        (spec_of(entry(start=3.0, end=3.0)), "before it starts"),
        (spec_of(entry(end=9.0)), "beyond the timeline's 8 s"),
        (spec_of(entry(start=float("nan"))), "entries[0].start must be a finite number"),
        (spec_of(entry(end=float("inf"))), "entries[0].end must be a finite number"),
        (spec_of(entry(start="0")), "entries[0].start must be a number"),
        (spec_of(entry(start=True)), "entries[0].start must be a number"),
        (spec_of(entry(start=1.0, end=1.1)), "shortest span"),
        ({"length": 100, "entries": [entry(start=0.5, end=50)]}, "integer frame"),
        ({"length": 100, "entries": [entry(start=0, end=120)]}, "beyond the timeline's 100 frames"),
        (spec_of(entry("a", "right_arm", 0, 4), entry("b", "right_arm", 2, 6)), "both control right_collar"),
        (
            spec_of(entry(end=8.0), entry("b", ["left_arm", "left_leg"], 2, 6)),
            "entries[0] (lower_body) and entries[1] (left_arm+left_leg)",
        ),
    ],
)
def test_bad_specs_give_one_line_errors(spec, message):
    with pytest.raises(InputError) as error:
        tl.parse_timeline(spec)
    text = str(error.value)
    assert message in text and "\n" not in text and len(text) < 300


def test_same_part_back_to_back_is_fine():
    spec = tl.parse_timeline(spec_of(entry("a", "right_arm", 0, 4), entry("b", "right_arm", 4, 8)))
    assert [(e.start, e.end) for e in spec.entries] == [(0, 80), (80, 160)]


def test_timeline_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"length_seconds": NaN, "entries": []}')
    with pytest.raises(InputError, match="finite"):
        tl.load_timeline(bad)
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        tl.load_timeline(bad)
    with pytest.raises(InputError, match="not found"):
        tl.load_timeline(tmp_path / "missing.json")
    with pytest.raises(InputError, match=".json"):
        tl.load_timeline(tmp_path / "spec.yaml")


def test_edit_span_validation():
    assert tl.validate_span(None, 100) == (0, 100)
    assert tl.validate_span((1.0, 2.5), 100) == (20, 50)
    for span, message in [
        ((2.0, 1.0), "before it starts"),
        ((0.0, 6.0), "beyond the motion's 5 s"),
        ((-1.0, 2.0), ">= 0"),
        ((0.0, math.nan), "finite"),
        ((1.0, 1.05), "shortest span"),
        ((1.0,), "two numbers"),
    ]:
        with pytest.raises(InputError, match=message):
            tl.validate_span(span, 100)


# --------------------------------------------------------------------------------------- windows, transforms


@pytest.mark.parametrize("total", [40, 130, 196, 197, 400, 599, 1200])
def test_windows_cover_the_motion(total):
    windows = tl.plan_windows(total, 196, 32)
    assert windows[0].start == 0 and windows[-1].stop == total
    assert len({w.length for w in windows}) == 1
    for w in windows:
        assert w.length % sk.UNIT_LENGTH == 0 and sk.MIN_FRAMES <= w.length <= sk.MAX_FRAMES
        assert w.valid <= w.length and w.valid > w.overlap
    for before, after in zip(windows, windows[1:], strict=False):
        assert after.overlap == 32 and after.start == before.stop - 32
    assert (len(windows) == 1) == (total <= 196)


def test_window_transform_round_trips(real_joints):
    rng = np.random.default_rng(0)
    for _ in range(5):
        transform = tl.PlanarTransform(float(rng.uniform(-np.pi, np.pi)), *map(float, rng.normal(size=2) * 3))
        world = transform.to_world(real_joints)
        np.testing.assert_allclose(transform.to_window(world), real_joints, atol=1e-12)
        np.testing.assert_allclose(transform.to_world(transform.to_window(world)), world, atol=1e-12)
        np.testing.assert_allclose(world[..., 1], real_joints[..., 1])  # heights untouched
        # The window frame of any posed frame: pelvis above the origin, facing +Z.
        frame = tl.window_frame(world[77])
        local = frame.to_window(world[77])
        np.testing.assert_allclose(local[sk.PELVIS, [0, 2]], 0.0, atol=1e-12)
        assert abs(tl.facing_yaw(local)) < 1e-9
        np.testing.assert_allclose(frame.to_world(frame.to_window(world)), world, atol=1e-12)
    # The data's own canonical frame is already a window frame.
    assert abs(tl.facing_yaw(real_joints[0])) < 1e-5


def test_lock_weights_and_crossfade():
    w = tl.lock_weights(100, sk.RIGHT_ARM, 40, 80, margin=8)
    others = [j for j in range(sk.NUM_JOINTS) if j not in sk.RIGHT_ARM]
    assert (w[:, others] == 1).all() and (w[:40] == 1).all() and (w[80:] == 1).all()
    arm = w[:, sk.RIGHT_WRIST]
    assert (arm[48:72] == 0).all()
    assert np.all(np.diff(arm[40:49]) <= 0) and np.all(np.diff(arm[71:80]) >= 0) and 0.9 < arm[40] < 1
    open_end = tl.lock_weights(100, sk.RIGHT_ARM, 40, 100, margin=8, soft_end=False)
    assert (open_end[50:, sk.RIGHT_WRIST] == 0).all()
    short = tl.lock_weights(100, sk.RIGHT_ARM, 40, 52, margin=8)  # margins capped at a quarter of the span
    assert (short[43:49, sk.RIGHT_WRIST] == 0).all()
    fade = tl.crossfade_weights(32)
    assert 0 < fade[0] < 0.02 and 0.98 < fade[-1] < 1 and np.all(np.diff(fade) > 0)
    np.testing.assert_allclose(fade + fade[::-1], 1.0)


# --------------------------------------------------------------------------------------- stub pipelines


def _rest_pose() -> np.ndarray:
    pose = np.zeros((sk.NUM_JOINTS, 3))
    for joint in range(1, sk.NUM_JOINTS):
        pose[joint] = pose[sk.PARENTS[joint]] + sk.CANONICAL_OFFSETS[joint]
    pose[:, 1] += 0.95
    return pose


def circle_walk(frames: int, speed=1.2, turn=0.35) -> np.ndarray:
    """A rigid body walking on a circle, starting at the origin facing +Z (a window's canonical start)."""
    t = np.arange(frames) / sk.FPS
    yaw = turn * t
    pelvis = np.stack([speed / turn * (1 - np.cos(yaw)), np.zeros_like(t), speed / turn * np.sin(yaw)], -1)
    body = _rest_pose() - _rest_pose()[sk.PELVIS] * [1, 0, 1]
    out = np.stack([tl.PlanarTransform(float(a), 0.0, 0.0).to_world(body) for a in yaw])
    return out + pelvis[:, None]


class StubPipe:
    """Stands in for MaskControlPipeline: returns `motion_fn(length)` with its controlled joints snapped to
    their targets, and records every call."""

    def __init__(self, motion_fn):
        self.motion_fn = motion_fn
        self.calls = []

    def __call__(self, texts, lengths, *, control=None, schedule=None, seed=None, finish=True):
        assert not finish, "the timeline generates its windows without the rig solve"
        length = lengths[0]
        joints = self.motion_fn(length, seed)
        signal = control[0] if control else None
        if signal is not None:
            joints = np.where(signal.mask[..., None], signal.targets, joints)
        self.calls.append({"text": texts[0], "length": length, "signal": signal, "seed": seed})
        return MotionOutput(
            list(texts),
            [length],
            np.zeros((1, length, 263), np.float32),
            joints[None].astype(np.float32),
            joints[None].astype(np.float32),
            np.zeros((1, 1, 1)),
        )


def test_chained_windows_continue_one_motion_exactly():
    # Every window of the stub walks the same circle from its own canonical start: if the window transforms
    # are right, the stitched minute is the one analytic circle, with no seam at all.
    pipe = StubPipe(lambda length, seed: circle_walk(length))
    spec = frames_spec(1200, entry("a person walks in a circle", "lower_body", 0, 1200))
    result = tl.generate_timeline(pipe, spec, seed=0, finish=False)
    assert result.joints.shape == (1200, 22, 3)
    np.testing.assert_allclose(result.joints, circle_walk(1200), atol=2e-5)
    assert len(result.windows) == len(tl.plan_windows(1200)) == 8
    assert all(w["overlap_mismatch"]["max_cm"] < 1e-3 for w in result.windows[1:])
    # Each later window's first frames are controlled on all joints (the overlap), in the window's frame.
    later = [c for c in pipe.calls if c["signal"] is not None]
    assert len(later) == 7 and all(
        c["signal"].mask[:32].all() and not c["signal"].mask[32:].any() for c in later
    )
    for call in later:
        first = call["signal"].targets[0]
        np.testing.assert_allclose(first[sk.PELVIS, [0, 2]], 0.0, atol=1e-6)
        assert abs(tl.facing_yaw(first)) < 1e-6


def test_refinement_controls_everything_but_the_part_in_its_span():
    rng = np.random.default_rng(0)
    pipe = StubPipe(lambda length, seed: rng.normal(size=(length, 22, 3)))
    result = tl.generate_timeline(pipe, EXAMPLES / "timeline_walk_wave.json", seed=5, finish=False)
    base, first, second = pipe.calls
    assert base["text"] == "a person walks forward" and base["signal"] is None  # the legs' entry covers all
    assert result.entries[0]["passes"] == [{"window": 0, "mode": "base", "frames": [0, 160]}]
    assert [c["text"] for c in (first, second)] == [
        "a person raises both arms above the head",
        "a person waves with the right hand",
    ]
    wave = second["signal"]
    free = ~wave.mask
    assert (
        free[:, list(sk.RIGHT_ARM)].any()
        and not free[:, [j for j in range(22) if j not in sk.RIGHT_ARM]].any()
    )
    frames = np.flatnonzero(free[:, sk.RIGHT_WRIST])
    assert frames.min() >= 40 and frames.max() < 100 and free[48:92, list(sk.RIGHT_ARM)].all()
    soft = wave.weights[40:100, sk.RIGHT_WRIST]
    assert ((soft > 0) & (soft < 1)).sum() >= 8  # soft borders
    # The stub keeps controlled joints exactly: outside the wave's part and span the result is the prior one.
    kept = kept_mask(160, sk.RIGHT_ARM, 40, 100)
    np.testing.assert_allclose(result.joints[kept], wave.targets[kept], atol=1e-6)
    assert len({c["seed"] for c in pipe.calls}) == 3


def test_windows_take_the_entries_active_in_them():
    pipe = StubPipe(lambda length, seed: circle_walk(length))
    spec = frames_spec(
        400,
        entry("walks", "lower_body", 0, 200),
        entry("jogs", "lower_body", 200, 400),
        entry("waves", "right_arm", 50, 120),
    )
    result = tl.generate_timeline(pipe, spec, seed=0, finish=False)
    texts = [w["base_text"] for w in result.windows]
    assert texts == ["walks", "walks, then jogs", "jogs"]
    assert [len(w["passes"]) for w in result.windows] == [2, 3, 1]  # window 0: base + wave; 1: base + both
    assert result.entries[2]["passes"][0]["frames"] == [50, 120]


def test_windowed_edit_keeps_the_edit_into_an_overlap(real_joints):
    # Free joints come back 5 m up, controlled ones exactly on target: the edited region is easy to see.
    pipe = StubPipe(lambda length, seed: np.tile([0.0, 5.0, 0.0], (length, 22, 1)))
    world = tl.PlanarTransform(-2.0, 0.3, 4.0).to_world(real_joints)
    windows = tl.plan_windows(len(world))
    assert [(w.start, w.stop) for w in windows] == [(0, 116), (84, 199)]
    result = tl.edit_motion(
        pipe, world, "right_arm", "waves", span=(2.0, 5.0), finish=False
    )  # frames 40-100: ends in the overlap
    assert len(pipe.calls) == 1  # window 1 has nothing left to edit
    arm = list(sk.RIGHT_ARM)
    np.testing.assert_allclose(result.joints[47:93, arm, 1], 5.0, atol=1e-5)  # edited up to the soft border
    others = [j for j in range(22) if j not in sk.RIGHT_ARM]
    np.testing.assert_allclose(result.joints[:, others], world[:, others], atol=1e-4)
    np.testing.assert_allclose(result.joints[:40], world[:40], atol=1e-4)
    np.testing.assert_allclose(result.joints[100:], world[100:], atol=1e-4)


def test_joined_base_prompt_and_short_tails():
    pipe = StubPipe(lambda length, seed: circle_walk(length))
    spec = frames_spec(
        400, entry("a person walks.", "lower_body", 0, 160), entry("a person jogs", "lower_body", 160, 400)
    )
    result = tl.generate_timeline(pipe, spec, seed=0, finish=False)
    window = result.windows[1]
    assert window["base_text"] == "a person walks, then jogs"
    # The walk runs only 4 frames past window 1's overlap (frames 124-156): no pass of its own there.
    assert [(p["mode"], p["entry"]) for p in window["passes"]] == [("base", None), ("refine", 1)]
    assert [p["window"] for p in result.entries[0]["passes"]] == [0]


# ------------------------------------------------------------------------------------ the tiny pipeline


def test_timeline_on_tiny_pipeline(tiny_pipeline):
    walk = entry("a person walks", "whole_body", 0, 130)
    base = tl.generate_timeline(tiny_pipeline, frames_spec(130, walk), seed=3)
    both = tl.generate_timeline(
        tiny_pipeline, frames_spec(130, walk, entry("a person waves", "right_arm", 40, 90)), seed=3
    )
    assert base.joints.shape == both.joints.shape == (130, 22, 3) and both.features.shape == (130, 263)
    drift = kept_drift(
        both.stitched, base.stitched, sk.RIGHT_ARM, 40, 90
    )  # the windows, before the rig solve
    # Random tiny weights, `fast` schedule: measured mean 2.8 cm, p95 8.3 cm (paper schedule: ~1 cm mean).
    assert drift.mean() < 0.06 and np.percentile(drift, 95) < 0.15
    report = both.entries[1]["passes"][0]
    assert report["mode"] == "refine" and report["locked"]["mean_cm"] == pytest.approx(
        drift.mean() * 100, abs=0.01
    )
    assert json.dumps(both.report())  # timeline.json is plain JSON


def test_long_timeline_has_no_seams(tiny_pipeline):
    spec = frames_spec(
        320,
        entry("a person walks forward", "lower_body", 0, 320),
        entry("a person waves", "right_arm", 80, 240),
    )
    result = tl.generate_timeline(tiny_pipeline, spec, seed=0)
    assert result.joints.shape == (320, 22, 3) and len(result.windows) == 2
    jumps = tl.border_jumps(result.joints, tl.window_borders(result.windows))
    # Measured (seeds 0/1/2): 9.0/6.0/4.9 cm per frame at the window borders vs 8.4/9.8/9.5 cm p99 elsewhere;
    # random weights move a lot every frame. The exact seam test is the stub one above.
    assert jumps["max_at_borders"] <= 1.25 * jumps["p99_elsewhere"]
    assert result.windows[1]["overlap_mismatch"]["mean_cm"] < 15  # measured 5.6-7.6 cm


def test_edit_keeps_the_other_parts(tiny_pipeline, real_joints):
    world = tl.PlanarTransform(0.7, 1.5, -2.0).to_world(real_joints)  # 199 frames: two windows, off-origin
    result = tl.edit_motion(
        tiny_pipeline, world, "upper_body", "a person waves with both hands", span=(1.0, 4.0)
    )
    assert result.joints.shape == world.shape
    np.testing.assert_allclose(result.source, world, atol=1e-4)  # already on the canonical skeleton
    drift = kept_drift(result.joints, world, sk.UPPER_BODY, 20, 80)
    assert drift.mean() < 0.06  # measured 2.4 cm with `fast` on random weights
    assert result.report["kept_error"]["mean_cm"] == pytest.approx(drift.mean() * 100, abs=0.01)
    assert [len(w["passes"]) for w in result.report["windows"]] == [1, 0]  # the span lies in window 0
    np.testing.assert_allclose(
        result.joints[130:], world[130:], atol=0.01
    )  # untouched window: the input (1 cm)
    assert result.report["kept_error_against"] == "input"
    with pytest.raises(InputError, match="keeps nothing"):
        tl.edit_motion(tiny_pipeline, world, "whole_body", "walks")
    with pytest.raises(InputError, match="unknown body part"):
        tl.edit_motion(tiny_pipeline, world, "tail", "wags")


# ------------------------------------------------------------------------------------------------- CLI


def test_cli_rejects_bad_input_before_writing(tmp_path, capsys, tiny_model_dir):
    from maskcontrol.apps.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(spec_of(entry(part="tentacle"))))
    out = tmp_path / "out"
    assert main(["timeline", str(bad), "--out", str(out), "--model", str(tiny_model_dir)]) == 2
    error = capsys.readouterr().err
    assert error.startswith("error: ") and "unknown body part" in error and error.count("\n") == 1
    motion = tmp_path / "m.npy"
    np.save(motion, circle_walk(60).astype(np.float32))
    for args, message in [
        (["--part", "tail"], "unknown body part"),
        (["--part", "right_arm", "--span", "1", "9"], "beyond the motion"),
        (["--part", "right_arm", "--schedule", "slow"], "unknown schedule"),
    ]:
        assert (
            main(["edit", str(motion), "waves", "--out", str(out), "--model", str(tiny_model_dir), *args])
            == 2
        )
        assert message in capsys.readouterr().err
    assert not out.exists()


def run_cli_fast(args, out, model_dir):
    """`maskcontrol ARGS --out OUT --model MODEL_DIR`, without logits optimisation or video: the exit code."""
    from maskcontrol.apps.cli import main

    return main([*args, "--out", str(out), "--model", str(model_dir), "--schedule", "none", "--no-video"])


def test_cli_timeline_and_edit_write_folders(tmp_path, tiny_model_dir):
    out = tmp_path / "timeline"
    assert run_cli_fast(["timeline", str(EXAMPLES / "timeline_walk_wave.json")], out, tiny_model_dir) == 0
    timeline = json.loads((out / "timeline.json").read_text())
    assert [e["part"] for e in timeline["entries"]] == ["lower_body", "right_arm", "left_arm+right_arm"]
    assert np.load(out / "joints.npy").shape == (160, 22, 3)
    edited = tmp_path / "edit"
    edit = ["edit", str(out / "motion.bvh"), "a person waves", "--part", "right_arm", "--span", "1", "3"]
    assert run_cli_fast(edit, edited, tiny_model_dir) == 0
    report = json.loads((edited / "report.json").read_text())
    assert report["kind"] == "edit" and report["span_frames"] == [20, 60]
    assert np.load(edited / "joints.npy").shape == (160, 22, 3)
