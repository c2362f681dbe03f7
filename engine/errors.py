"""The one exception type that means "the user's input is unusable" (CLI exit status 2)."""


class UsageError(Exception):
    """Bad arguments or unusable input; the message is one line and names the problem."""
