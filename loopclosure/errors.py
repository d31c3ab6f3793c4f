"""Exceptions that carry a one-line message meant for the user."""


class LoopClosureError(Exception):
    """Base class: the command line prints the message, without a traceback, and exits 1."""


class LoopClosureWarning(UserWarning):
    """Base class of the package's warnings: the command line prints each as one line."""


class ConfigError(LoopClosureError):
    """A configuration key is unknown, has the wrong type or is out of range."""


class PluginError(LoopClosureError):
    """A plugin is unknown, failed to build, or returned something that breaks its contract."""


class InputError(LoopClosureError):
    """An input file or folder is missing, unreadable or not what it should be."""


class UnreadableFileError(InputError):
    """One file of a sequence cannot be read or decoded; ``path`` names it, so a skipped frame can."""

    def __init__(self, message: str, path: str | None = None) -> None:  # path optional: exceptions are re-made from args
        super().__init__(message)
        self.path = path
