"""Exceptions the CLI turns into one-line messages (exit code 2)."""


class LocbenchError(Exception):
    """A user mistake or bad input: the message names the file and line or the option."""


class ConfigError(LocbenchError):
    """An unknown configuration key, a value of the wrong type, or a bad preset."""


class FolderTaken(ConfigError):
    """A job folder holds another localizer's job (another identity, or another scene,
    localizer or seed under the same folder name) that the command may not replace."""


class DatasetError(LocbenchError):
    """A dataset folder, split file, pose line or image that cannot be used."""


class JobFailed(Exception):
    """A localizer could not complete one job (e.g. a map that does not reconstruct).

    The runner records the message for that job and goes on with the others.
    """
