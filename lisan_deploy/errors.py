"""One exception type for every user-facing error, so command-line tools print one line and exit non-zero."""


class LisanError(Exception):
    """A problem with the user's input (a file, a name, a value), stated in one line."""


def shorten(text: str, limit: int = 120) -> str:
    """`text` cut at a word boundary to at most `limit` characters, with an ellipsis if cut: for
    quoting a library's long exception message inside a one-line error."""
    if len(text) <= limit:
        return text
    return text[:limit].rsplit(" ", 1)[0] + " ..."
