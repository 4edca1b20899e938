"""How failures reach the browser: as one `gr.Error` line each. Bad input (`InputError`) says what is
wrong; anything unexpected in a generation is logged with its traceback and named by its type only."""

import functools
import html
import logging
from collections.abc import Callable

import gradio as gr

from maskcontrol.errors import InputError, one_line

logger = logging.getLogger("maskcontrol.apps.web")

MAX_MESSAGE_CHARS = 300  # the longest error line the UI shows


def fail(message: object) -> gr.Error:
    """The one-line error the UI shows (gr.Error)."""
    line = html.escape(one_line(message, MAX_MESSAGE_CHARS), quote=False)
    return gr.Error(line, duration=None, print_exception=False)


def input_errors_shown(handler: Callable) -> Callable:
    """Wraps `handler` so that bad input (InputError) reaches the UI as its one line (gr.Error)."""

    @functools.wraps(handler)
    def shown(*args, **kwargs):
        try:
            return handler(*args, **kwargs)
        except InputError as error:
            raise fail(str(error)) from None

    return shown


def reported_in_one_line(generate: Callable) -> Callable:
    """Wraps `generate` so that every failure reaches the UI as one line (gr.Error): bad input says what is
    wrong, anything unexpected is logged with its traceback and named by its type only."""
    shown = input_errors_shown(generate)

    @functools.wraps(generate)
    def reported(*args, **kwargs):
        try:
            return shown(*args, **kwargs)
        except gr.Error:
            raise
        except Exception as error:
            logger.exception("generation failed")
            raise fail(
                f"generation failed ({type(error).__name__}); the server log has the details"
            ) from None

    return reported
