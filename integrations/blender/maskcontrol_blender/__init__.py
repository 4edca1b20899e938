"""MaskControl for Blender: generate a human motion from a prompt, controlled by empties placed in the scene,
with a local `maskcontrol serve` server, and import it on a rig (or retarget it onto your armature).

The 3D viewport's sidebar (N) has a "MaskControl" tab. This file holds only `bl_info` and (un)register: the
Blender parts are in `ui.py` and `rig.py`, the plain-Python parts (targets, names, the HTTP client, the
response, the posing maths) in modules that never import bpy, so they can be tested without Blender.
"""

bl_info = {
    "name": "MaskControl",
    "author": "maskcontrol",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar (N) > MaskControl",
    "description": "Text-to-motion with joint targets from empties, via a local `maskcontrol serve`",
    "category": "Animation",
}


def register():
    from . import ui

    ui.register()


def unregister():
    from . import ui

    ui.unregister()
