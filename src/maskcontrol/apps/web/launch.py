"""Starting the web app: `create_app` loads the model into a `MaskControlApp`, `launch_app` builds its page
and serves it on this machine (no share link, uploads capped at MAX_UPLOAD_BYTES, errors as one line)."""

from pathlib import Path

import gradio as gr

from maskcontrol.apps.web.app import MaskControlApp
from maskcontrol.apps.web.limits import DEFAULT_MAX_QUEUE, MAX_UPLOAD_BYTES
from maskcontrol.apps.web.presets import default_examples_dir
from maskcontrol.apps.web.ui import build_app
from maskcontrol.errors import InputError
from maskcontrol.generation.pipeline import MaskControlPipeline


def create_app(
    model_dir: str | Path | None = None,
    *,
    allow_paper: bool = False,
    examples_dir: str | Path | None = None,
    max_queue: int = DEFAULT_MAX_QUEUE,
    video: bool = True,
    work_dir: str | Path | None = None,
) -> MaskControlApp:
    """Load the model (the bundled one by default) and set up the app (not yet built or served)."""
    if isinstance(max_queue, bool) or not isinstance(max_queue, int) or not 1 <= max_queue <= 1000:
        raise InputError("max-queue must be an integer in 1..1000")
    pipe = MaskControlPipeline.from_pretrained(model_dir)
    examples = Path(examples_dir) if examples_dir is not None else default_examples_dir()
    return MaskControlApp(
        pipe,
        model_label=str(model_dir) if model_dir else "bundled",
        allow_paper=allow_paper,
        examples_dir=examples,
        max_queue=max_queue,
        video=video,
        work_dir=Path(work_dir) if work_dir else None,
    )


def launch_app(
    model_dir: str | Path | None = None,
    *,
    host: str = "127.0.0.1",
    port: int = 7860,
    max_queue: int = DEFAULT_MAX_QUEUE,
    allow_paper: bool = False,
    examples_dir: str | Path | None = None,
    block: bool = True,
) -> gr.Blocks:
    """Build and serve the app; returns the gr.Blocks (blocking until interrupted when `block`)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError("port must be an integer in 0..65535")
    app = create_app(model_dir, allow_paper=allow_paper, examples_dir=examples_dir, max_queue=max_queue)
    demo = build_app(app)
    demo.launch(
        server_name=host,
        server_port=port,
        share=False,
        inbrowser=False,
        ssr_mode=False,
        max_file_size=MAX_UPLOAD_BYTES,
        allowed_paths=[str(app.work_dir)],
        show_error=False,
        prevent_thread_lock=not block,
        quiet=False,
        footer_links=["api"],
        run_history=False,
        mcp_server=False,
    )
    return demo
