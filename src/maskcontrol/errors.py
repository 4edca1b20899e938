"""The one exception type for bad user input.

Library code raises `InputError` (a `ValueError`) with a one-line message that says what is wrong and how to fix
it; the CLI turns it into that line on stderr and exit code 2, with no traceback.
"""


class InputError(ValueError):
    """Bad input from a user: a file, a spec, an argument. The message is shown as is, on one line.

    Line breaks and other whitespace runs inside the message (a file name or a value quoted from the input)
    are folded into single spaces, so the message is always one line whatever the input held.
    """

    def __init__(self, message: object = "") -> None:
        super().__init__(" ".join(str(message).split()))
