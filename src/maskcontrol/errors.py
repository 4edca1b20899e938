"""The one exception type for bad user input, and the one way to put a message on one line.

Library code raises `InputError` (a `ValueError`) with a one-line message that says what is wrong and how to
fix it; the CLI, the web app and the server turn it into that line (CLI: stderr and exit code 2), with no
traceback.
"""

MAX_QUOTED_CHARS = 200  # an error text quoted from elsewhere (an exception, a user's value) is cut to this


def one_line(text: object, limit: int | None = None) -> str:
    """`text` with every run of whitespace (line breaks included) folded into one space, cut to
    `limit` chars."""
    folded = " ".join(str(text).split())
    return folded if limit is None else folded[:limit]


def describe_error(error: BaseException) -> str:
    """'TypeName: message' of an exception raised by code we do not own (a user's module), on one line."""
    return one_line(f"{type(error).__name__}: {error}", MAX_QUOTED_CHARS)


class InputError(ValueError):
    """Bad input from a user: a file, a spec, an argument. The message is shown as is, on one line.

    Line breaks and other whitespace runs inside the message (a file name or a value quoted from the input)
    are folded into single spaces, so the message is always one line whatever the input held.
    """

    def __init__(self, message: object = "") -> None:
        super().__init__(one_line(message))
