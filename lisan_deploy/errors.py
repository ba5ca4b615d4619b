"""One exception type for every user-facing error, so command-line tools print one line and exit non-zero."""


class LisanError(Exception):
    """A problem with the user's input (a file, a name, a value), stated in one line."""
