"""The one exception type that means "the user gave us bad input".

Every command catches :class:`InputError` at the top (``superlidar.cli``) and turns it into one
line on stderr and exit status 2. Library code raises it for anything the user can fix: a missing
or corrupt bag, an unknown topic or message type, empty or NaN scans, a weights file of the wrong
shape. Programming errors stay ordinary exceptions (a traceback is the right answer for those).
"""


class InputError(Exception):
    """Bad user input: shown as one line, exit status 2."""


def one_line(text: object, limit: int = 160) -> str:
    """``text`` on one line, at most ``limit`` characters, cut at a word boundary ("...")."""
    text = " ".join(str(text).split())
    if len(text) <= limit:
        return text
    cut = text[:limit - 3].rsplit(" ", 1)[0].rstrip(" ,;:")
    return cut + "..."
