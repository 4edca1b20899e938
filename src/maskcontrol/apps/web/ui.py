"""The page: `build_app(app)` lays out the gr.Blocks (prompt, length, seed, schedule, presets, uploads, the
floor plan with its joint picker and points table, the results) and wires its events to a `MaskControlApp`.

Canvas and points events run one at a time, in order, in their own queue lane; the Generate button goes
through the main queue (one generation at a time, `app.max_queue` waiting).
"""

import inspect
from collections.abc import Callable

import gradio as gr

from maskcontrol.apps.web.app import MaskControlApp
from maskcontrol.apps.web.limits import (
    DEFAULT_LENGTH,
    KEEP_RESULTS_S,
    MAX_FRAMES,
    MAX_TEXT_CHARS,
    MIN_FRAMES,
    UNITS,
    cell_number,
)
from maskcontrol.apps.web.points import (
    COLUMNS,
    DEFAULT_HEIGHTS,
    FRAME_MODES,
    MODES,
    rows_are_valid,
    table_rows,
)
from maskcontrol.apps.web.presets import NO_PRESET
from maskcontrol.apps.web.reporting import input_errors_shown
from maskcontrol.apps.web.results import ERROR_COLUMNS
from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk


def _as_generate_event(generate: Callable, progress_bar) -> Callable:
    """`generate` as the handler of the Generate button: it takes the UI values in generate's parameter
    order and returns the outputs (video, top view, errors, files, status).

    Gradio reads a handler's signature: the parameter names name the API's inputs (required, as the UI
    sends every value), and a parameter whose default is a `gr.Progress` gets the request's progress bar.
    So the handler wears generate's parameters, without their defaults and with `progress` defaulting to
    `progress_bar`, instead of a copy of the parameter list."""

    def on_generate(*values):
        r = generate(*values)
        return r.video, r.top_view, r.preview, r.errors, r.files, r.status

    signature = inspect.signature(generate)
    parameters = [
        p.replace(default=progress_bar if p.name == "progress" else inspect.Parameter.empty)
        for p in signature.parameters.values()
    ]
    on_generate.__signature__ = signature.replace(
        parameters=parameters, return_annotation=inspect.Signature.empty
    )
    return on_generate


def build_app(app: MaskControlApp) -> gr.Blocks:
    """The gr.Blocks of `app`, queued (one generation at a time, `app.max_queue` waiting); not yet served."""
    on_generate = _as_generate_event(app.generate, gr.Progress())

    def on_click(
        points,
        joint,
        height,
        length,
        unit,
        frame_mode,
        mode,
        preset,
        control_file,
        objective_file,
        evt: gr.SelectData,
    ):
        rows = input_errors_shown(app.add_point)(points, joint, height, length, unit, frame_mode, evt.index)
        return rows, app.canvas_image(rows, mode, preset, control_file, objective_file, length, unit)

    def on_undo(points, length, unit, frame_mode, *canvas_args):
        rows = table_rows(points)[:-1]
        rows = app.refresh_frames(rows, length, unit, frame_mode) if rows_are_valid(rows) else rows
        return rows, app.canvas_image(rows, *canvas_args, length, unit)

    def on_clear(*canvas_args):
        return [], app.canvas_image([], *canvas_args)

    def on_frames(points, length, unit, frame_mode, *canvas_args):
        rows = input_errors_shown(app.refresh_frames)(points, length, unit, frame_mode)
        return rows, app.canvas_image(rows, *canvas_args, length, unit)

    def on_heights(points, joint, height, *canvas_args):
        rows = input_errors_shown(app.set_heights)(points, joint, height)
        return rows, app.canvas_image(rows, *canvas_args)

    def on_preset(label, points, mode, control_file, objective_file, length, unit):
        chosen = app.presets.get(label)
        text = gr.update() if chosen is None or not chosen.text else chosen.text
        new_length, new_unit = (
            (length, unit)
            if chosen is None or chosen.length is None
            else (max(MIN_FRAMES, min(MAX_FRAMES, chosen.length)), "frames")
        )
        image = app.canvas_image(points, mode, label, control_file, objective_file, new_length, new_unit)
        return text, new_length, new_unit, image

    def on_unit(length, unit):
        try:
            number = cell_number(length, "length")
        except InputError:
            return gr.update()
        return round(number / sk.FPS, 2) if unit == "seconds" else int(round(number * sk.FPS))

    schedules_help = (
        "fast: a little logits optimisation (default); accurate: 7.5x more, for dense or many-joint "
        "targets; none: the control branch only"
    ) + ("; paper: the authors' ~1,600 optimisation steps (slow)" if app.allow_paper else "")
    with gr.Blocks(title="MaskControl", delete_cache=(1800, KEEP_RESULTS_S)) as demo:
        gr.Markdown(
            "## MaskControl: text-to-motion with joint control\n"
            "Describe a motion, optionally add joint targets on the floor plan (click to add points), "
            "pick a preset or upload a control / objective file, then **Generate**."
            + (f"  Model: `{app.model_label}`." if app.model_label else "")
        )
        with gr.Row():
            with gr.Column(scale=1, min_width=320):
                text = gr.Textbox(
                    label="Prompt",
                    value="a person walks forward",
                    max_length=MAX_TEXT_CHARS,
                    lines=2,
                    elem_id="prompt",
                )
                with gr.Row():
                    length = gr.Number(
                        label=f"Length ({MIN_FRAMES}..{MAX_FRAMES} frames)",
                        value=DEFAULT_LENGTH,
                        elem_id="length",
                    )
                    unit = gr.Radio(list(UNITS), value="frames", label="Unit", elem_id="unit")
                with gr.Row():
                    seed = gr.Number(label="Seed", value=0, precision=0, elem_id="seed")
                    schedule = gr.Radio(
                        list(app.schedules),
                        value="fast",
                        label="Optimisation",
                        info=schedules_help,
                        elem_id="schedule",
                    )
                preset = gr.Dropdown(
                    list(app.presets),
                    value=NO_PRESET,
                    label="Preset",
                    info="HSI objectives and the files in examples/",
                    elem_id="preset",
                )
                with gr.Accordion("Upload a control, objective or timeline", open=False):
                    control_file = gr.File(
                        label="Control (.json or .npy)",
                        file_types=[".json", ".npy"],
                        type="filepath",
                        elem_id="control-file",
                    )
                    objective_file = gr.File(
                        label="Objective (.json; no Python objectives)",
                        file_types=[".json"],
                        type="filepath",
                        elem_id="objective-file",
                    )
                    timeline_file = gr.File(
                        label="Timeline spec (.json)",
                        file_types=[".json"],
                        type="filepath",
                        elem_id="timeline-file",
                    )
                generate = gr.Button("Generate", variant="primary", elem_id="generate")
                status = gr.Markdown("", elem_id="status")
            with gr.Column(scale=1, min_width=420):
                with gr.Row():
                    joint = gr.Dropdown(list(sk.JOINT_NAMES), value="pelvis", label="Joint", elem_id="joint")
                    height = gr.Number(
                        label="Height (m) of new points",
                        value=DEFAULT_HEIGHTS["pelvis"],
                        elem_id="height",
                    )
                with gr.Row():
                    mode = gr.Radio(
                        list(MODES),
                        value="keyframes",
                        label="Canvas",
                        info="keyframes: one target per click; path: clicks joined into a path "
                        "over all frames",
                        elem_id="mode",
                    )
                    frame_mode = gr.Radio(
                        list(FRAME_MODES), value="spread evenly", label="Frames", elem_id="frame-mode"
                    )
                gr.Markdown(
                    "**Floor plan** (seen from above, the body starts at the origin facing up the "
                    "page): click to add a target for the chosen joint at that spot."
                )
                canvas = gr.Image(
                    value=app.canvas_image(),
                    label="Floor plan",
                    show_label=False,
                    interactive=False,
                    type="numpy",
                    format="png",
                    buttons=[],
                    elem_id="canvas",
                    height=app.geometry.size,
                    width=app.geometry.size,
                )
                with gr.Row():
                    undo = gr.Button("Undo last point", size="sm", elem_id="undo")
                    clear = gr.Button("Clear points", size="sm", elem_id="clear")
                    heights = gr.Button(
                        "Apply height to all points of the joint", size="sm", elem_id="apply-height"
                    )
                points = gr.Dataframe(
                    value=[],
                    headers=COLUMNS,
                    type="array",
                    interactive=True,
                    column_count=len(COLUMNS),
                    label="Points (editable)",
                    datatype=["str", "number", "number", "number", "number"],
                    elem_id="points",
                )
        with gr.Row():
            video = gr.Video(label="Animation", interactive=False, elem_id="video")
            top_view = gr.Image(
                label="Top view with targets", interactive=False, type="filepath", elem_id="top-view"
            )
            preview = gr.Model3D(
                label="3D (motion.glb: the rig with its animation; drag to turn)",
                interactive=False,
                elem_id="preview",
                clear_color=(0.95, 0.95, 0.95, 1.0),
            )
        with gr.Row():
            errors = gr.Dataframe(
                headers=ERROR_COLUMNS,
                value=[],
                label="Per-joint control errors",
                interactive=False,
                elem_id="errors",
            )
            files = gr.File(label="Downloads", file_count="multiple", interactive=False, elem_id="downloads")

        canvas_inputs = [mode, preset, control_file, objective_file]
        # Canvas and points events run one at a time, in order, in their own queue lane (not behind a
        # generation): concurrent, unqueued events raced, e.g. a length change that re-spreads the (still
        # empty) points answered after the first click and wiped its point (seen in the browser test).
        light = dict(queue=True, concurrency_id="canvas", concurrency_limit=1, show_progress="hidden")
        canvas.select(
            on_click,
            [points, joint, height, length, unit, frame_mode, *canvas_inputs],
            [points, canvas],
            **light,
        )
        undo.click(on_undo, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light)
        clear.click(on_clear, [*canvas_inputs, length, unit], [points, canvas], **light)
        heights.click(
            on_heights, [points, joint, height, *canvas_inputs, length, unit], [points, canvas], **light
        )
        for trigger in (length.submit, length.blur, frame_mode.input):
            trigger(on_frames, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light)
        unit.input(on_unit, [length, unit], [length], **light).then(
            on_frames, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light
        )
        for trigger in (points.input, mode.input, control_file.change, objective_file.change):
            trigger(
                lambda p, *a: app.canvas_image(p, *a),
                [points, *canvas_inputs, length, unit],
                [canvas],
                **light,
            )
        preset.input(
            on_preset,
            [preset, points, mode, control_file, objective_file, length, unit],
            [text, length, unit, canvas],
            **light,
        ).then(on_frames, [points, length, unit, frame_mode, *canvas_inputs], [points, canvas], **light)
        joint.input(lambda j: DEFAULT_HEIGHTS.get(j, 0.9), [joint], [height], **light)
        generate.click(
            on_generate,
            [  # in generate()'s parameter order
                text,
                length,
                unit,
                seed,
                schedule,
                preset,
                control_file,
                objective_file,
                timeline_file,
                points,
                mode,
                frame_mode,
            ],
            [video, top_view, preview, errors, files, status],
            api_name="generate",
            concurrency_id="generate",
        )
    demo.queue(default_concurrency_limit=1, max_size=app.max_queue)
    return demo
