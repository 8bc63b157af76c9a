"""Errors the command line reports as one line, without a traceback."""


class CommandError(Exception):
    """A user error: bad arguments, a missing file, a capability not yet available."""


class NotYetAvailable(CommandError):
    """A capability the appliance maps out but has not built yet."""

    def __init__(self, what: str, issue: str) -> None:
        super().__init__(f"{what} is not yet available (it lands with the {issue} issue)")
