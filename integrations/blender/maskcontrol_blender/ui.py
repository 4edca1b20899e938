"""The Blender UI: the scene's settings, the operators (Generate, Cancel, Retarget, Check server, Add target)
and the panel in the 3D viewport's sidebar (tab "MaskControl").

Generate, from the panel's button (invoke), sends the request from a background thread
(`client.GenerateJob`) and polls it with a modal timer every 0.1 s: Blender keeps drawing, the panel shows
the seconds spent, Cancel (or Esc) stops waiting at once, and the job times out after the panel's timeout.
From a script or in background mode (`bpy.ops.maskcontrol.generate()`, execute) it waits for the answer
(again at most the timeout) and imports it before returning. Errors are reported with
``self.report({'ERROR'}, ...)`` (the status bar; a RuntimeError for a script).

No ``from __future__ import annotations`` here: Blender reads the property annotations as objects.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import client, names, rig
from . import motion as motion_module
from . import targets as targets_module

TIMER_S = 0.1
SCHEDULE_ITEMS = [
    ("fast", "Fast", "a short logits optimisation (the default)"),
    ("accurate", "Accurate", "more optimisation steps: targets met more closely, slower"),
    ("none", "None", "no optimisation: fastest, targets only through the control branch and the rig solve"),
]
JOINT_ITEMS = [(name, name, f"an empty named {name}") for name in names.JOINT_NAMES]


class _State:
    """What the add-on knows between operator calls (not saved with the file)."""

    def __init__(self):
        self.job = None  # the running client.GenerateJob
        self.status = ""  # one line for the panel
        self.summary = ""  # the last result's control errors and timings
        self.last_response = None  # the last answer's JSON (dict), for scripts
        self.last_motion = None  # ... as a motion.Motion


STATE = _State()


def _redraw(context) -> None:
    wm = context.window_manager
    for window in getattr(wm, "windows", []):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def _poll_armature(self, obj) -> bool:
    return obj.type == "ARMATURE" and not rig.is_canonical_rig(obj)


class MASKCONTROL_PG_settings(bpy.types.PropertyGroup):
    prompt: StringProperty(
        name="Prompt",
        description="what the person does (at most 300 characters)",
        default="a person walks forward and waves",
        maxlen=client.MAX_TEXT_CHARS,
    )
    length: IntProperty(name="Length", description="frames at 20 fps (40..196)", default=120, min=40, max=196)
    seed: IntProperty(
        name="Seed",
        description="the same request and seed give the same motion",
        default=0,
        min=0,
        max=client.MAX_SEED,
    )
    schedule: EnumProperty(name="Schedule", items=SCHEDULE_ITEMS, default="fast")
    server_url: StringProperty(
        name="Server", description="the URL of `maskcontrol serve`", default=client.DEFAULT_URL
    )
    timeout: FloatProperty(
        name="Timeout",
        description="seconds to wait for the server's answer",
        default=client.DEFAULT_TIMEOUT_S,
        min=5.0,
        max=3600.0,
    )
    target_armature: PointerProperty(
        name="Target",
        description="an armature with SMPL (Pelvis, L_Hip, ...) or Mixamo (Hips, LeftUpLeg, ...) bone names "
        "to retarget the motion onto (empty: only the MaskControl rig)",
        type=bpy.types.Object,
        poll=_poll_armature,
    )
    result_rig: PointerProperty(
        name="Rig", description="the MaskControl rig of the last result", type=bpy.types.Object
    )
    set_scene: BoolProperty(
        name="Set scene to 20 fps",
        description="set the frame rate to 20 fps and the end frame to the motion's last frame",
        default=True,
    )
    reuse_rig: BoolProperty(
        name="Reuse the rig",
        description="put each new motion on the last MaskControl rig (a new action)",
        default=True,
    )
    new_joint: EnumProperty(name="Joint", items=JOINT_ITEMS, default="right_wrist")


# ------------------------------------------------------------------------------------------- targets


def _location_key_frames(obj) -> list:
    animation = obj.animation_data
    action = animation.action if animation is not None else None
    if action is None:
        return []
    frames = set()
    for fcurve in getattr(action, "fcurves", []):
        if fcurve.data_path == "location":
            frames.update(point.co[0] for point in fcurve.keyframe_points)
    return sorted(frames)


def scene_empties(scene) -> list:
    """Every empty of the scene as a targets.SceneEmpty (world positions at its keyframes, Blender axes);
    the scene goes back to its current frame afterwards."""
    current = scene.frame_current, scene.frame_subframe
    empties = [obj for obj in scene.objects if obj.type == "EMPTY"]
    keyed = {obj.name: _location_key_frames(obj) for obj in empties}
    wanted = sorted({f for name, frames in keyed.items() if names.joint_for_name(name) for f in frames})
    at: dict = {}
    try:
        for frame in wanted:
            whole = int(frame // 1)
            scene.frame_set(whole, subframe=float(frame - whole))
            for obj in empties:
                if frame in keyed[obj.name]:
                    at[(obj.name, frame)] = tuple(obj.matrix_world.translation)
    finally:
        if wanted:
            scene.frame_set(current[0], subframe=current[1])
    return [
        targets_module.SceneEmpty(
            obj.name,
            tuple(obj.matrix_world.translation),
            tuple((f, at[(obj.name, f)]) for f in keyed[obj.name] if (obj.name, f) in at),
        )
        for obj in empties
    ]


def prepare(context):
    """(request body, collected targets) from the scene; ClientError / TargetError for bad input."""
    scene = context.scene
    settings = scene.maskcontrol
    collected = targets_module.collect_targets(
        scene_empties(scene),
        frame_start=scene.frame_start,
        frame_current=scene.frame_current,
        length=settings.length,
    )
    body = client.build_request(
        settings.prompt,
        length=settings.length,
        seed=settings.seed,
        schedule=settings.schedule,
        control=collected.spec(settings.length),
    )
    return body, collected


def summary_of(report: dict) -> str:
    errors = report.get("control_error") or {}
    timings = report.get("timings") or {}
    parts = []
    if errors.get("targets"):
        mean, worst = errors.get("mean_cm", 0), errors.get("max_cm", 0)
        parts.append(f"{errors['targets']} targets: mean {mean:.2f} cm, max {worst:.2f} cm")
        unmet = (report.get("unmet_targets") or {}).get("count")
        if unmet:
            parts.append(f"{unmet} missed by > {report['unmet_targets'].get('threshold_cm', 2):g} cm")
    if "generation_s" in timings:
        parts.append(f"{timings['generation_s']:.1f} s")
    return "; ".join(parts)


# ----------------------------------------------------------------------------------------- operators


class MASKCONTROL_OT_generate(bpy.types.Operator):
    """Generate a motion from the prompt and the target empties with the MaskControl server"""

    bl_idname = "maskcontrol.generate"
    bl_label = "Generate"
    bl_options = {"REGISTER", "UNDO"}

    _timer = None
    _job = None
    _collected = None

    @classmethod
    def poll(cls, context):
        return STATE.job is None and context.scene is not None

    def _start(self, context) -> bool:
        settings = context.scene.maskcontrol
        try:
            body, self._collected = prepare(context)
            self._job = client.GenerateJob(settings.server_url, body, timeout=settings.timeout)
        except (client.ClientError, targets_module.TargetError) as error:
            STATE.status = f"Error: {error}"
            self.report({"ERROR"}, str(error))
            return False
        STATE.job = self._job.start()
        STATE.summary = ""
        count = len(self._collected.targets)
        STATE.status = f"Generating ({count} target{'s' if count != 1 else ''})..."
        return True

    def invoke(self, context, event):
        if not self._start(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_S, window=context.window)
        wm.modal_handler_add(self)
        _redraw(context)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
        elif event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not job.poll():
            STATE.status = f"Generating: {job.elapsed:.0f} s (Esc or Cancel stops it)"
            _redraw(context)
            return {"PASS_THROUGH"}
        self._stop_timer(context)
        return self._finish(context, job)

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        self._job.wait()
        return self._finish(context, self._job)

    def cancel(self, context):  # Blender ends the modal operator (a file is loaded, the window closes)
        if self._job is not None:
            self._job.cancel()
        self._stop_timer(context)
        STATE.job = None

    def _stop_timer(self, context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None

    def _finish(self, context, job):
        STATE.job = None
        try:
            if job.error is not None:
                if job.cancelled:
                    STATE.status = "Cancelled"
                    self.report({"WARNING"}, "MaskControl: generation cancelled")
                else:
                    STATE.status = f"Error: {job.error}"
                    self.report({"ERROR"}, job.error)
                return {"CANCELLED"}
            try:
                motion = motion_module.parse_response(job.result)
            except motion_module.MotionError as error:
                STATE.status = f"Error: {error}"
                self.report({"ERROR"}, str(error))
                return {"CANCELLED"}
            return self._import(context, job.result, motion)
        finally:
            _redraw(context)

    def _import(self, context, response, motion):
        scene = context.scene
        settings = scene.maskcontrol
        STATE.last_response, STATE.last_motion = response, motion
        reuse = settings.result_rig if settings.reuse_rig else None
        frame_start = scene.frame_start
        try:
            obj = rig.import_motion(context, motion, seed=settings.seed, frame_start=frame_start, reuse=reuse)
        except Exception as error:  # a Blender error while building: said, never a traceback in the UI
            STATE.status = f"Error: import failed: {error}"
            self.report({"ERROR"}, f"MaskControl: importing the motion failed: {error}")
            return {"CANCELLED"}
        settings.result_rig = obj
        if settings.set_scene:
            scene.render.fps, scene.render.fps_base = rig.FPS, 1.0
            scene.frame_end = frame_start + motion.frames - 1
        notes = []
        target = settings.target_armature
        if target is not None:
            try:
                _, retarget_notes = rig.retarget(
                    context, motion, target, frame_start=frame_start, seed=settings.seed
                )
                notes.append(f"retargeted onto {target.name}")
                notes.extend(n for n in retarget_notes if n.startswith("no "))
                obj.hide_set(True)
            except rig.RigError as error:
                self.report({"ERROR"}, f"MaskControl: {error}")
                notes.append(f"retarget failed: {error}")
        scene.frame_set(scene.frame_current)
        STATE.summary = summary_of(motion.report)
        STATE.status = f"Done: {obj.name}, {motion.frames} frames" + (
            f"; {'; '.join(notes)}" if notes else ""
        )
        self.report(
            {"INFO"}, f"MaskControl: {STATE.status}" + (f" ({STATE.summary})" if STATE.summary else "")
        )
        return {"FINISHED"}


class MASKCONTROL_OT_cancel(bpy.types.Operator):
    """Stop waiting for the server (it drops the generation)"""

    bl_idname = "maskcontrol.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return STATE.job is not None

    def execute(self, context):
        STATE.job.cancel()
        STATE.status = "Cancelling..."
        return {"FINISHED"}


class MASKCONTROL_OT_retarget(bpy.types.Operator):
    """Retarget the MaskControl rig's motion onto the target armature (a new action on it)"""

    bl_idname = "maskcontrol.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        settings = context.scene.maskcontrol
        return settings.target_armature is not None and rig.is_canonical_rig(settings.result_rig)

    def execute(self, context):
        settings = context.scene.maskcontrol
        source = settings.result_rig
        try:
            motion = rig.motion_from_rig(context, source)
            _, notes = rig.retarget(
                context,
                motion,
                settings.target_armature,
                frame_start=int(source.get("maskcontrol_frame_start", context.scene.frame_start)),
                seed=int(source.get("maskcontrol_seed", 0)),
            )
        except rig.RigError as error:
            self.report({"ERROR"}, f"MaskControl: {error}")
            return {"CANCELLED"}
        STATE.status = f"Retargeted {source.name} onto {settings.target_armature.name}; " + "; ".join(notes)
        self.report({"INFO"}, f"MaskControl: {STATE.status}")
        return {"FINISHED"}


class MASKCONTROL_OT_check_server(bpy.types.Operator):
    """Ask the server for its model and limits (GET /info, 3 s at most)"""

    bl_idname = "maskcontrol.check_server"
    bl_label = "Check server"

    def execute(self, context):
        url = context.scene.maskcontrol.server_url
        try:
            info = client.server_info(url, timeout=3.0)
        except client.ClientError as error:
            STATE.status = f"Error: {error}"
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        queue = info.get("queue") or {}
        STATE.status = (
            f"Server OK: {info.get('model') or 'bundled model'} on {info.get('device', '?')}, "
            f"schedules {', '.join(info.get('schedules', []))}, {queue.get('waiting', 0)} waiting"
        )
        self.report({"INFO"}, STATE.status)
        return {"FINISHED"}


class MASKCONTROL_OT_add_target(bpy.types.Operator):
    """Add an empty named after a joint at the 3D cursor (key its location to make targets at frames)"""

    bl_idname = "maskcontrol.add_target"
    bl_label = "Add target empty"
    bl_options = {"REGISTER", "UNDO"}

    joint: EnumProperty(name="Joint", items=JOINT_ITEMS, default="right_wrist")

    def invoke(self, context, event):
        self.joint = context.scene.maskcontrol.new_joint
        return self.execute(context)

    def execute(self, context):
        obj = bpy.data.objects.new(self.joint, None)
        obj.empty_display_type = "SPHERE"
        obj.empty_display_size = 0.05
        obj.location = context.scene.cursor.location
        (context.collection or context.scene.collection).objects.link(obj)
        for other in context.view_layer.objects.selected:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        return {"FINISHED"}


# ------------------------------------------------------------------------------------------------ panel


def _target_summary(scene) -> tuple[list[str], int]:
    lines, ignored = [], 0
    for obj in sorted((o for o in scene.objects if o.type == "EMPTY"), key=lambda o: o.name):
        joint = names.joint_for_name(obj.name)
        if joint is None:
            ignored += 1
            continue
        keys = len(_location_key_frames(obj))
        what = f"{keys} key{'s' if keys != 1 else ''}" if keys else "current frame"
        label = obj.name if names.normalise(obj.name) == names.normalise(joint) else f"{obj.name} ({joint})"
        lines.append((label, what))
    return lines, ignored


class MASKCONTROL_PT_panel(bpy.types.Panel):
    bl_label = "MaskControl"
    bl_idname = "MASKCONTROL_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "MaskControl"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.maskcontrol
        layout.prop(settings, "prompt", text="")
        col = layout.column(align=True)
        col.prop(settings, "length")
        col.prop(settings, "seed")
        layout.row().prop(settings, "schedule", expand=True)

        box = layout.box()
        box.label(text="Target empties", icon="EMPTY_AXIS")
        lines, ignored = _target_summary(context.scene)
        for label, what in lines[:8]:
            row = box.split(factor=0.62)
            row.label(text=label)
            row.label(text=what)
        if len(lines) > 8:
            box.label(text=f"... and {len(lines) - 8} more")
        if not lines:
            box.label(text="none (name empties after joints)")
        if ignored:
            box.label(text=f"{ignored} other empt{'ies' if ignored != 1 else 'y'} ignored")
        row = box.row(align=True)
        row.prop(settings, "new_joint", text="")
        row.operator(MASKCONTROL_OT_add_target.bl_idname, text="Add", icon="ADD")

        box = layout.box()
        box.label(text="Rig", icon="ARMATURE_DATA")
        box.prop(settings, "target_armature")
        box.prop(settings, "reuse_rig")
        box.prop(settings, "set_scene")

        box = layout.box()
        box.label(text="Server", icon="URL")
        box.prop(settings, "server_url", text="")
        row = box.row(align=True)
        row.prop(settings, "timeout")
        row.operator(MASKCONTROL_OT_check_server.bl_idname, text="", icon="FILE_REFRESH")

        col = layout.column()
        col.scale_y = 1.5
        if STATE.job is None:
            col.operator(MASKCONTROL_OT_generate.bl_idname, icon="PLAY")
        else:
            col.operator(MASKCONTROL_OT_cancel.bl_idname, icon="CANCEL")
        row = layout.row()
        row.enabled = settings.target_armature is not None and rig.is_canonical_rig(settings.result_rig)
        row.operator(MASKCONTROL_OT_retarget.bl_idname, icon="CON_ARMATURE")
        width = max(16, int(context.region.width / (9.5 * context.preferences.system.ui_scale)))
        if STATE.status:
            icon = "ERROR" if STATE.status.startswith("Error") else "INFO"
            _wrapped(layout, STATE.status, icon, width)
        if STATE.summary:
            _wrapped(layout, STATE.summary, "CHECKMARK", width)


def _wrapped(layout, text: str, icon: str, width: int) -> None:
    words, line, first = text.split(), "", True
    col = layout.column(align=True)
    for word in words:
        if line and len(line) + 1 + len(word) > width:
            col.label(text=line, icon=icon if first else "BLANK1")
            line, first = word, False
        else:
            line = f"{line} {word}".strip()
    if line:
        col.label(text=line, icon=icon if first else "BLANK1")


CLASSES = (
    MASKCONTROL_PG_settings,
    MASKCONTROL_OT_generate,
    MASKCONTROL_OT_cancel,
    MASKCONTROL_OT_retarget,
    MASKCONTROL_OT_check_server,
    MASKCONTROL_OT_add_target,
    MASKCONTROL_PT_panel,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.maskcontrol = PointerProperty(type=MASKCONTROL_PG_settings)


def unregister():
    if STATE.job is not None:
        STATE.job.cancel()
        STATE.job = None
    del bpy.types.Scene.maskcontrol
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
