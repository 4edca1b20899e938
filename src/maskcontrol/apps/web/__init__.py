"""`maskcontrol app`: a local Gradio web app over `MaskControlPipeline`.

Layout: a prompt, a length (frames or seconds), a seed and an optimisation schedule; a joint picker and a
top-view *canvas* (a picture of the floor, 10 m x 10 m around the start) on which every click adds a target
for the chosen joint at the clicked (x, z) and the chosen height; an editable table of those points (joint,
x, z, height, frame); presets (the HSI objectives and the files in examples/); uploads of a control
(.json/.npy), an objective (.json; never Python objectives) and a timeline spec. Generating shows the
animation, the top view with the targets, the per-joint errors and download links (BVH, joints .npy, the
report and the control used).

Canvas: a plain `gr.Image` whose `.select` event reports the clicked pixel in the picture's own pixel grid
(Gradio corrects for the displayed size), turned into metres by `CanvasGeometry`. Two modes:
  keyframes  each point is one target; frames spread evenly over the motion (or taken from the table);
  path       the points of a joint are the vertices of a polyline, resampled by arc length over every frame
             (or, with table frames, interpolated in time between the vertices' frames).
Heights: each point has its own height (the "height" box sets it for new points, "apply height to all"
sets it for every point of the joint: a height per path).

Everything that turns UI values into library inputs is a pure function (tested without a browser);
generation goes through `MaskControlPipeline` and `folders.write_motion_folder`, one temporary folder per
request. Bad input raises `gr.Error` with one line; anything unexpected is logged and reported in one line.
Requests are queued (one generation at a time, `max_queue` waiting), so concurrent users wait.

Modules: `limits` (caps and the checks of form values), `points` (the points table -> ControlSignal),
`canvas` (pixels <-> metres, drawing the floor plan), `presets` (the preset menu), `scene` (what a preset
and the uploads add), `results` (what a request shows), `reporting` (errors as one gr.Error line), `app`
(`MaskControlApp`: state and handlers), `ui` (`build_app`: the page), `launch` (`create_app`, `launch_app`).

Gradio is imported at module level by the modules that use it; its import (a few seconds) is paid only by
`maskcontrol app`, as the CLI imports this package inside `cmd_app` and nowhere else.
"""

import os

# Before any submodule imports gradio (a package's __init__ runs before its submodules): offline, no
# telemetry calls.
os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")

from maskcontrol.apps.web.launch import create_app, launch_app
from maskcontrol.apps.web.ui import build_app

__all__ = ["build_app", "create_app", "launch_app"]
