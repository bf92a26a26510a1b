"""Errors a user can cause and fix; the CLI prints them as one line, never a traceback."""


class ProbeMDEError(Exception):
    """Base class: a problem with the user's input, files or configuration."""


class DatasetError(ProbeMDEError):
    """A dataset directory is missing, incomplete, corrupt or does not match what was asked."""


class CheckpointError(ProbeMDEError):
    """A weights file or its config is missing, corrupt, or of another architecture/profile."""


class SceneError(ProbeMDEError):
    """A scene description is malformed or out of range."""
