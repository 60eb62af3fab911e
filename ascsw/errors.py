"""The one exception type for user errors.

Anything the user can fix (a bad path, a wrong option, a corrupt file) raises `AscswError` with a message that
names the file or option and the fix; the CLIs turn it into one line on stderr and exit code 1, no traceback.
Everything else is a bug and keeps its traceback.
"""


class AscswError(Exception):
    """A problem with the user's input, reported as a message rather than a traceback."""
