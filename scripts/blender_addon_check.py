"""Drive the MaskControl Blender add-on in a real Blender, headless, against a running `maskcontrol serve`.

    blender -b --factory-startup --python-exit-code 1 -P scripts/blender_addon_check.py -- \
        --url http://127.0.0.1:8000 --zip maskcontrol_blender-0.1.0.zip --out result.json
    python scripts/blender_addon_check.py --url ... --zip ... --out ...      # a Python with the bpy module

It installs the add-on from its zip (Preferences > Add-ons > Install, `bpy.ops.preferences.addon_install`,
into BLENDER_USER_SCRIPTS when set) and enables it (or, with --addon-dir, imports it from that folder),
places empties (pelvis keyed at scene frames 1 and 41, right_wrist unkeyed at the current frame 31, an
unrelated empty), runs the Generate operator (synchronously: `bpy.ops.maskcontrol.generate()`), and checks:

- the MaskControl rig's bone heads, in world space and turned back to our axes, against the targets;
- ... against the server's global_positions at every frame and joint;
- Retarget onto an SMPL-named armature with the canonical proportions but other bone orientations and an
  object transform (world heads against global_positions), and onto a Mixamo-named one (``mixamorig:``,
  an FBX-like transform: rotated 90 degrees about X, scale 0.01, centimetres; 1.15 times larger; arms in
  an A-pose; extra bones): its bones point the canonical bones' way and its hips move 1.15 times as far;
- errors in the UI: a server that is not there, a keyframe outside the motion, a target the server refuses.

Lines start with "[addon-check]"; --out gets the numbers as JSON. Any failed check raises (exit code 1).
"""

import argparse
import array
import http.server
import json
import math
import os
import socket
import sys
import threading
import time
import traceback
from pathlib import Path

import bpy  # first: with the bpy module, importing it puts addon_utils on sys.path

PREFIX = "[addon-check]"
ROOT = Path(__file__).resolve().parent.parent
LENGTH = 60
PELVIS_KEYS = {1: (0.0, 0.92, 0.0), 41: (0.0, 0.92, 0.6)}  # scene frame -> ours (metres, Y up)
WRIST_FRAME, WRIST = 31, (-0.35, 1.3, 0.7)
TARGET_TOLERANCE_M = 0.02
FK_TOLERANCE_M = 0.001
DIRECTION_TOLERANCE_DEG = 0.5


def say(text: str) -> None:
    print(f"{PREFIX} {text}", flush=True)


def blender(v):  # ours -> Blender
    return (v[0], -v[2], v[1])


def ours(v):  # Blender -> ours
    return (v[0], v[2], -v[1])


def check(condition: bool, message: str) -> None:
    if not condition:
        raise SystemExit(f"{PREFIX} FAILED: {message}")


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser()
    parser.add_argument("--url", required=True)
    parser.add_argument("--zip", type=Path, help="the add-on zip to install")
    parser.add_argument("--addon-dir", type=Path, help="or: the folder holding maskcontrol_blender/")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--closed-url", default="http://127.0.0.1:9", help="a URL nothing listens on")
    parser.add_argument(
        "--gui", type=Path, help="GUI mode (Blender with a window, under Xvfb): screenshots into this folder"
    )
    return parser.parse_args(argv)


def enable_addon(args):
    import addon_utils

    if args.zip is not None:
        bpy.ops.preferences.addon_install(filepath=str(args.zip.resolve()), overwrite=True)
        addon_utils.modules_refresh()
        module = addon_utils.enable("maskcontrol_blender", default_set=True, handle_error=None)
        check(module is not None, "the add-on did not enable from the zip")
        how = f"installed from {args.zip.name} into {Path(module.__file__).parent.parent}"
    else:
        sys.path.insert(0, str((args.addon_dir or ROOT / "integrations" / "blender").resolve()))
        import maskcontrol_blender as module

        module.register()
        how = f"registered from {Path(module.__file__).parent}"
    check(hasattr(bpy.types.Scene, "maskcontrol"), "the add-on registered no scene settings")
    check(hasattr(bpy.ops.maskcontrol, "generate"), "the add-on registered no generate operator")
    return sys.modules["maskcontrol_blender.ui"], how


def clear_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)


def add_empty(name, location):
    obj = bpy.data.objects.new(name, None)
    obj.empty_display_type = "SPHERE"
    obj.empty_display_size = 0.05
    obj.location = location
    bpy.context.scene.collection.objects.link(obj)
    return obj


def place_targets(scene):
    pelvis = add_empty("pelvis", blender(PELVIS_KEYS[1]))
    for frame, position in PELVIS_KEYS.items():
        pelvis.location = blender(position)
        pelvis.keyframe_insert("location", frame=frame)
    add_empty("right_wrist", blender(WRIST))
    add_empty("not a joint", (3.0, 3.0, 0.0))
    scene.frame_start, scene.frame_end = 1, 250
    scene.frame_set(WRIST_FRAME)
    targets = [("pelvis", f - 1, p) for f, p in PELVIS_KEYS.items()]
    targets.append(("right_wrist", WRIST_FRAME - 1, WRIST))
    return targets


def world_head(obj, bone_name):
    return obj.matrix_world @ obj.pose.bones[bone_name].head


def run_generate(expect_error=None):
    """bpy.ops.maskcontrol.generate(); with expect_error, the RuntimeError's text must hold it."""
    started = time.perf_counter()
    try:
        result = bpy.ops.maskcontrol.generate()
    except RuntimeError as error:
        text = " ".join(str(error).split())
        check(expect_error is not None, f"generate failed: {text}")
        check(expect_error in text, f"expected an error with {expect_error!r}, got {text!r}")
        return text, time.perf_counter() - started
    check(expect_error is None, f"generate should have failed with {expect_error!r}, returned {result}")
    check(result == {"FINISHED"}, f"generate returned {result}")
    return None, time.perf_counter() - started


def build_armature(name, bones, *, matrix_world=None):
    """An armature object; bones: [(name, parent or None, head world, tail world, roll)]."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    if matrix_world is not None:
        obj.matrix_world = matrix_world
    bpy.context.view_layer.update()
    inverse = obj.matrix_world.inverted()
    for other in bpy.context.view_layer.objects.selected:
        other.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    made = {}
    for bone_name, parent, head, tail, roll in bones:
        bone = data.edit_bones.new(bone_name)
        bone.head, bone.tail = inverse @ head, inverse @ tail
        bone.roll = roll
        if parent is not None:
            bone.parent = made[parent]
        made[bone_name] = bone
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def main():
    from mathutils import Matrix, Vector

    args = parse_args()
    results = {"blender": bpy.app.version_string, "python": sys.version.split()[0]}
    say(f"Blender {bpy.app.version_string}, Python {results['python']}, background {bpy.app.background}")
    ui, how = enable_addon(args)
    say(f"add-on {how}")
    clear_scene()
    scene = bpy.context.scene
    targets = place_targets(scene)
    settings = scene.maskcontrol
    settings.prompt = "a person walks forward and waves"
    settings.length, settings.seed, settings.schedule = LENGTH, 0, "fast"
    settings.server_url, settings.timeout = args.url, 120.0

    # ---------------------------------------------------------------------------- generate and import
    _, seconds = run_generate()
    response = ui.STATE.last_response
    rig = settings.result_rig
    check(rig is not None and rig.type == "ARMATURE", "no MaskControl rig after Generate")
    check(
        response["report"]["targets"] == 3, f"the request had {response['report']['targets']} targets, not 3"
    )
    check(scene.render.fps == 20 and scene.frame_end == scene.frame_start + LENGTH - 1, "scene not set")
    server_s = response["report"]["timings"]["generation_s"]
    say(f"generate: {seconds:.2f} s in Blender, {server_s:.2f} s generating on the server")
    say(f"status: {ui.STATE.status} | {ui.STATE.summary}")
    names = dict(zip(response["joint_names"], response["rig_joint_names"], strict=True))
    target_errors = []
    for joint, frame, position in targets:
        scene.frame_set(scene.frame_start + frame)
        head = ours(world_head(rig, names[joint]))
        error = math.dist(head, position)
        target_errors.append(error)
        say(
            f"target {joint:>11} frame {frame:2d}: rig {tuple(round(c, 4) for c in head)} "
            f"target {position} error {error * 100:.2f} cm"
        )
    worst = 0.0
    for t, frame_positions in enumerate(response["global_positions"]):
        scene.frame_set(scene.frame_start + t)
        for joint, server in zip(response["rig_joint_names"], frame_positions, strict=True):
            worst = max(worst, math.dist(ours(world_head(rig, joint)), server))
    server_errors = response["report"]["control_error"]
    say(
        f"rig vs targets: max {max(target_errors) * 100:.2f} cm (server's report: max "
        f"{server_errors['max_cm']:.2f} cm); rig vs global_positions: max {worst * 1000:.4f} mm over "
        f"{len(response['global_positions'])} frames x 22 joints"
    )
    check(max(target_errors) < TARGET_TOLERANCE_M, "a target is missed by more than 2 cm")
    check(worst < FK_TOLERANCE_M, "the rig is more than 1 mm from the server's global_positions")
    results.update(
        generate_s=round(seconds, 3),
        target_errors_cm=[round(e * 100, 3) for e in target_errors],
        server_max_cm=server_errors["max_cm"],
        global_positions_max_mm=round(worst * 1000, 5),
        frames=len(response["global_positions"]),
    )

    # --------------------------------------------------------------------------------- retargeting
    offsets = [Vector(blender(o)) for o in response["offsets"]]
    parents = response["parents"]
    rest = [Vector((0.0, 0.0, 0.0))]
    for j in range(1, 22):
        rest.append(rest[parents[j]] + offsets[j])
    lift = Vector((0.0, 0.0, -min(p.z for p in rest)))

    # (a) SMPL names, the canonical rest (world), bones all pointing up with rolls, the object turned
    turned = Matrix.Translation((0.4, -0.2, 0.1)) @ Matrix.Rotation(0.6, 4, "Z") @ Matrix.Scale(1.0, 4)
    smpl_bones = [
        (
            name,
            response["rig_joint_names"][parents[j]] if parents[j] >= 0 else None,
            rest[j] + lift,
            rest[j] + lift + Vector((0.0, 0.03, 0.08)),
            0.3 * j,
        )
        for j, name in enumerate(response["rig_joint_names"])
    ]
    smpl = build_armature("SMPL character", smpl_bones, matrix_world=turned)
    settings.target_armature = smpl
    check(bpy.ops.maskcontrol.retarget() == {"FINISHED"}, "retarget onto the SMPL armature failed")
    say(f"retarget (SMPL): {ui.STATE.status}")
    worst_smpl = 0.0
    for t, frame_positions in enumerate(response["global_positions"]):
        scene.frame_set(scene.frame_start + t)
        for joint, server in zip(response["rig_joint_names"], frame_positions, strict=True):
            worst_smpl = max(worst_smpl, math.dist(ours(world_head(smpl, joint)), server))
    say(f"retarget (SMPL, other bone orientations): max {worst_smpl * 1000:.4f} mm from global_positions")
    check(worst_smpl < FK_TOLERANCE_M, "the SMPL retarget is more than 1 mm from the global positions")

    # (b) Mixamo names with a prefix, an FBX-like object (rotated, scale 0.01, cm), 1.15x, an A-pose
    size = 1.15
    mixamo_names = [
        "Hips", "LeftUpLeg", "RightUpLeg", "Spine", "LeftLeg", "RightLeg", "Spine1", "LeftFoot", "RightFoot",
        "Spine2", "LeftToeBase", "RightToeBase", "Neck", "LeftShoulder", "RightShoulder", "Head", "LeftArm",
        "RightArm", "LeftForeArm", "RightForeArm", "LeftHand", "RightHand",
    ]  # fmt: skip
    a_pose = {16: 1, 17: -1, 18: 1, 19: -1, 20: 1, 21: -1}  # the arm joints, turned 40 degrees down
    heads = []
    for j in range(22):
        p = rest[j] * size
        if j in a_pose:
            shoulder = rest[16 if j % 2 == 0 else 17] * size
            p = shoulder + Matrix.Rotation(math.radians(40) * a_pose[j], 3, "Y") @ (p - shoulder)
        heads.append(p + lift * size)
    fbx = Matrix.Rotation(math.radians(90), 4, "X") @ Matrix.Scale(0.01, 4)
    mixamo_bones = []
    for j, name in enumerate(mixamo_names):
        child = next((c for c in range(22) if parents[c] == j), None)
        tail = heads[child] if child is not None and (heads[child] - heads[j]).length > 1e-3 else None
        tail = tail if tail is not None else heads[j] + Vector((0.0, 0.0, 0.06))
        parent = f"mixamorig:{mixamo_names[parents[j]]}" if parents[j] >= 0 else None
        mixamo_bones.append((f"mixamorig:{name}", parent, heads[j], tail, 0.0))
    mixamo_bones.append(("mixamorig:HeadTop_End", "mixamorig:Head", heads[15] + Vector((0, 0, 0.2)),
                         heads[15] + Vector((0, 0, 0.25)), 0.0))  # fmt: skip
    finger = heads[21] + Vector((-0.05, 0, 0))
    mixamo_bones.append(("mixamorig:RightHandIndex1", "mixamorig:RightHand", finger,
                         finger + Vector((-0.04, 0, 0)), 0.0))  # fmt: skip
    mixamo = build_armature("Mixamo character", mixamo_bones, matrix_world=fbx)
    settings.target_armature = mixamo
    check(bpy.ops.maskcontrol.retarget() == {"FINISHED"}, "retarget onto the Mixamo armature failed")
    say(f"retarget (Mixamo): {ui.STATE.status}")
    worst_angle, worst_hips = 0.0, 0.0
    for t, frame_positions in enumerate(response["global_positions"]):
        scene.frame_set(scene.frame_start + t)
        for j in range(22):
            child = next((c for c in range(22) if parents[c] == j and c not in (13, 14, 1, 2)), None)
            if child is None:
                continue
            a = world_head(mixamo, f"mixamorig:{mixamo_names[child]}") - world_head(
                mixamo, f"mixamorig:{mixamo_names[j]}"
            )
            b = Vector(blender(frame_positions[child])) - Vector(blender(frame_positions[j]))
            worst_angle = max(worst_angle, math.degrees(a.angle(b)))
        hips = ours(world_head(mixamo, "mixamorig:Hips"))
        worst_hips = max(worst_hips, math.dist(hips, [c * size for c in frame_positions[0]]))
    say(
        f"retarget (Mixamo, A-pose, 1.15x, FBX transform): bone directions within {worst_angle:.4f} deg, "
        f"hips {worst_hips * 1000:.4f} mm from 1.15 x the pelvis"
    )
    check(worst_angle < DIRECTION_TOLERANCE_DEG, "a Mixamo bone points away from the canonical bone")
    check(worst_hips < FK_TOLERANCE_M, "the Mixamo hips do not follow the scaled pelvis")
    # Generate with the target set: import and retarget in one go
    _, seconds = run_generate()
    check("Mixamo character" in mixamo.animation_data.action.name, "Generate did not retarget")
    check(not settings.result_rig.visible_get(), "the MaskControl rig should be hidden after a retarget")
    results.update(
        retarget_smpl_max_mm=round(worst_smpl * 1000, 5),
        retarget_mixamo_max_deg=round(worst_angle, 5),
        retarget_mixamo_hips_mm=round(worst_hips * 1000, 5),
    )
    settings.target_armature = None

    # ----------------------------------------------------------------------------------------- errors
    errors = {}
    settings.server_url = args.closed_url
    errors["unreachable"], _ = run_generate(expect_error="cannot reach the server")
    settings.server_url = args.url
    stray = add_empty("left_wrist", (0.3, 0.0, 1.0))
    stray.keyframe_insert("location", frame=500)
    errors["outside"], _ = run_generate(expect_error="outside the motion")
    bpy.data.objects.remove(stray, do_unlink=True)
    far = add_empty("R_Wrist", blender((-0.35, 6.0, 0.7)))  # the right wrist 6 m up, at the current frame
    far.keyframe_insert("location", frame=WRIST_FRAME + 2)
    errors["refused"], _ = run_generate(expect_error="HTTP 422")
    bpy.data.objects.remove(far, do_unlink=True)
    for kind, text in errors.items():
        say(f"error ({kind}): {text}")
    results["errors"] = errors

    # the other buttons: Check server, Add target empty
    check(bpy.ops.maskcontrol.check_server() == {"FINISHED"}, "Check server failed")
    check(ui.STATE.status.startswith("Server OK"), f"Check server said {ui.STATE.status!r}")
    say(f"check server: {ui.STATE.status}")
    scene.cursor.location = (0.2, -0.3, 1.1)
    check(bpy.ops.maskcontrol.add_target(joint="left_wrist") == {"FINISHED"}, "Add target failed")
    added = bpy.context.view_layer.objects.active
    check(added.type == "EMPTY" and added.name == "left_wrist", f"Add target made {added.name!r}")
    check(
        tuple(round(c, 6) for c in added.location) == (0.2, -0.3, 1.1), "the new empty is not at the cursor"
    )
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=1))
    say("all checks passed")


# ------------------------------------------------------------------------------------------------ GUI mode


class _SlowHandler(http.server.BaseHTTPRequestHandler):
    """A server that never answers in time (for Cancel, Esc and the timeout in the GUI)."""

    def log_message(self, *args):
        pass

    def do_POST(self):  # noqa: N802 - http.server's name
        self.rfile.read(int(self.headers.get("Content-Length", 0)))
        self.connection.settimeout(0.05)
        end = time.monotonic() + 60
        while time.monotonic() < end:
            try:
                if self.connection.recv(1, socket.MSG_PEEK) == b"":
                    return  # the client has gone
            except TimeoutError:
                pass
            except OSError:
                return


def _view3d(window):
    area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
    regions = {r.type: r for r in area.regions}
    return area, regions["WINDOW"], regions["UI"]


def _click(window, x, y):
    window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    window.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
    window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)


def _crop(source: Path, target: Path, box, scale: float = 1.0) -> None:
    """Save the part (x, y, width, height; pixels from the bottom left) of a PNG, optionally scaled."""
    image = bpy.data.images.load(str(source))
    width, height = image.size
    pixels = array.array("f", bytes(4 * 4 * width * height))  # no NumPy in Debian's Blender: a buffer
    image.pixels.foreach_get(pixels)
    x0, y0, w, h = (int(v) for v in box)
    cropped = array.array("f")
    for row in range(h):
        start = ((y0 + row) * width + x0) * 4
        cropped.extend(pixels[start : start + w * 4])
    out = bpy.data.images.new(target.stem, w, h, alpha=False)
    out.pixels.foreach_set(cropped)
    if scale != 1.0:
        out.scale(int(w * scale), int(h * scale))
    out.filepath_raw = str(target)
    out.file_format = "PNG"
    out.save()
    bpy.data.images.remove(image)
    bpy.data.images.remove(out)


def gui_steps(args, ui):
    """The GUI check, one step per timer call (yields the seconds to the next step)."""
    shots = args.gui
    shots.mkdir(parents=True, exist_ok=True)
    window = bpy.context.window_manager.windows[0]
    window.event_simulate(type="ESC", value="PRESS", x=10, y=10)  # the splash screen
    window.event_simulate(type="ESC", value="RELEASE", x=10, y=10)
    yield 0.5
    area, region, sidebar = _view3d(window)
    space = area.spaces.active
    space.show_region_ui = True
    space.overlay.show_floor, space.overlay.show_axis_x, space.overlay.show_axis_y = True, False, False
    yield 0.5
    area, region, sidebar = _view3d(window)
    width = sidebar.width
    for inside in (-2, 2, 5, 8, 5, 8):  # widen the sidebar: drag its left edge (grabbed inside), 80 px a time
        edge, middle = sidebar.x + inside, sidebar.y + sidebar.height // 2
        for y in (middle, middle + 1):
            window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=edge, y=y)
            yield 0.1
        window.event_simulate(type="LEFTMOUSE", value="PRESS", x=edge, y=middle)
        yield 0.1
        for x in (edge - 20, edge - 50, edge - 80):
            window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=middle)
            yield 0.05
        window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=edge - 80, y=middle)
        yield 0.3
        area, region, sidebar = _view3d(window)
        if sidebar.width > width + 120:
            break
    say(f"sidebar: {width} -> {sidebar.width} px wide")
    clear_scene()
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 250
    pelvis = add_empty("pelvis", blender((0.0, 0.92, 0.0)))
    for frame, position in ((1, (0.0, 0.92, 0.0)), (101, (0.0, 0.92, 2.4))):
        pelvis.location = blender(position)
        pelvis.keyframe_insert("location", frame=frame)
    wrist = add_empty("RightHand", blender((-0.35, 1.65, 1.5)))
    wrist.keyframe_insert("location", frame=61)
    for empty in (pelvis, wrist):
        empty.empty_display_size = 0.07
    scene.frame_set(61)
    settings = scene.maskcontrol
    settings.prompt = "a person walks forward and waves"
    settings.length, settings.seed, settings.schedule = 120, 1, "fast"
    settings.server_url, settings.timeout = args.url, 120.0
    area, region, sidebar = _view3d(window)
    tabs = sidebar.x + sidebar.width - 10  # the tabs' column: click down it until our panel is drawn
    for y in range(sidebar.y + sidebar.height - 30, sidebar.y, -12):
        _click(window, tabs, y)
        yield 0.05
        if _panel_shown(ui):
            break
    view = space.region_3d
    view.view_location = (0.0, -1.1, 0.85)
    view.view_distance = 3.9
    from mathutils import Euler

    view.view_rotation = Euler((math.radians(72), 0.0, math.radians(38)), "XYZ").to_quaternion()
    yield 0.5

    # Generate from the panel's path: invoke, the modal timer, the UI drawing all the while
    with bpy.context.temp_override(window=window, area=area, region=region):
        result = bpy.ops.maskcontrol.generate("INVOKE_DEFAULT")
    check(result == {"RUNNING_MODAL"}, f"invoke returned {result}")
    started, ticks, statuses = time.monotonic(), 0, set()
    while ui.STATE.job is not None:
        ticks += 1
        statuses.add(ui.STATE.status.split(":")[0])
        if ticks == 2:
            bpy.ops.screen.screenshot(filepath=str(shots / "generating_full.png"))
        check(time.monotonic() - started < 120, "the generation did not end")
        yield 0.1
    took = time.monotonic() - started
    say(f"GUI generate: {took:.2f} s, {ticks} timer steps while it ran, statuses {sorted(statuses)}")
    check(ui.STATE.status.startswith("Done"), f"the panel says {ui.STATE.status!r}")
    results = {"blender": bpy.app.version_string, "gui_generate_s": round(took, 3), "timer_steps": ticks}
    rig = settings.result_rig
    yield 0.3

    # motion paths of the pelvis and the right wrist, the pose at the wave
    for other in bpy.context.view_layer.objects.selected:
        other.select_set(False)
    bpy.context.view_layer.objects.active = rig
    rig.select_set(True)
    rig.data.display_type = "OCTAHEDRAL"
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.object.mode_set(mode="POSE")
        for bone in rig.data.bones:
            bone.select = bone.name in ("Pelvis", "R_Wrist")
        bpy.ops.pose.paths_calculate(display_type="RANGE", range="SCENE", bake_location="HEADS")
        for bone in rig.data.bones:
            bone.select = False
    paths = [b.name for b in rig.pose.bones if b.motion_path is not None]
    for bone in paths:
        path = rig.pose.bones[bone].motion_path
        path.use_custom_color, path.color, path.line_thickness = True, (1.0, 0.55, 0.1), 2
    say(f"motion paths: {paths}")
    shown = rig.pose.animation_visualization.motion_path
    shown.show_frame_numbers, shown.show_keyframe_highlight = False, False
    scene.frame_set(61)
    yield 1.0
    full = shots / "done_full.png"
    bpy.ops.screen.screenshot(filepath=str(full))
    yield 0.3
    space.show_region_ui = False  # the motion alone, in pose mode (Blender draws bone paths there)
    yield 1.0
    bpy.ops.screen.screenshot(filepath=str(shots / "motion_full.png"))
    space.show_region_ui = True
    yield 0.5
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.object.mode_set(mode="OBJECT")
    rig.select_set(False)
    area, region, sidebar = _view3d(window)
    height = min(sidebar.height, 640)  # the panel's part of the sidebar
    _crop(
        full,
        shots / "blender_panel.png",
        (sidebar.x, sidebar.y + sidebar.height - height, sidebar.width, height),
    )
    _crop(
        shots / "motion_full.png",
        shots / "blender_motion.png",
        (area.x, area.y, area.width, area.height),
        0.75,
    )

    # Esc, Cancel and the timeout against a server that never answers
    slow = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _SlowHandler)
    slow.daemon_threads = True
    threading.Thread(target=slow.serve_forever, daemon=True).start()
    settings.server_url = f"http://127.0.0.1:{slow.server_address[1]}"
    for how in ("Esc", "Cancel", "timeout"):
        settings.timeout = 5.0 if how == "timeout" else 120.0
        with bpy.context.temp_override(window=window, area=area, region=region):
            check(bpy.ops.maskcontrol.generate("INVOKE_DEFAULT") == {"RUNNING_MODAL"}, "invoke failed")
        yield 1.0  # this generator runs on Blender's timers: it comes back while the request waits
        check(ui.STATE.job is not None, "the job ended early")
        check(ui.STATE.status.startswith("Generating"), f"the panel says {ui.STATE.status!r} while waiting")
        asked = time.monotonic()
        if how == "Esc":
            window.event_simulate(type="ESC", value="PRESS", x=region.x + 50, y=region.y + 50)
            window.event_simulate(type="ESC", value="RELEASE", x=region.x + 50, y=region.y + 50)
        elif how == "Cancel":
            with bpy.context.temp_override(window=window, area=area, region=sidebar):
                bpy.ops.maskcontrol.cancel()
        while ui.STATE.job is not None:
            check(time.monotonic() - asked < 15, f"{how}: the job did not end")
            yield 0.05
        waited = time.monotonic() - asked
        say(f"GUI {how}: the job ended {waited:.2f} s later; the panel says {ui.STATE.status!r}")
        results[f"{how.lower()}_s"] = round(waited, 3)
        results[f"{how.lower()}_status"] = ui.STATE.status
        if how == "timeout":
            check("within 5 s" in ui.STATE.status, f"the timeout is not shown: {ui.STATE.status!r}")
            bpy.ops.screen.screenshot(filepath=str(shots / "timeout_full.png"))
        else:
            # the job ends at once; the modal sees it at its next timer step (a slow one under software GL)
            check(ui.STATE.status == "Cancelled" and waited < 3.0, f"{how} took {waited:.2f} s")
    slow.shutdown()
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=1))
    say("GUI checks passed")


def _panel_shown(ui) -> bool:
    return ui.STATE.__dict__.setdefault("_drawn", False)


def gui_main(args):
    ui, how = enable_addon(args)
    say(f"GUI, add-on {how}")
    panel = ui.MASKCONTROL_PT_panel
    original_draw = panel.draw

    def draw(self, context):  # notes that Blender drew our panel (its tab is the active one)
        ui.STATE._drawn = True
        original_draw(self, context)

    panel.draw = draw
    steps = gui_steps(args, ui)

    def tick():
        try:
            return next(steps)
        except StopIteration:
            bpy.ops.wm.quit_blender()
        except BaseException:
            traceback.print_exc()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(1)
        return None

    bpy.app.timers.register(tick, first_interval=1.0)


if bpy.app.background:
    main()
else:
    gui_main(parse_args())
if not bpy.app.binary_path:
    # Blender 4.2 as a Python module (bpy from PyPI) segfaults when the interpreter exits after a class with a
    # PointerProperty poll callback was registered, whatever the add-on: a three-line PropertyGroup shows it.
    # The checks are done: leave without the interpreter's teardown.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
