"""The one parent of every error a user can fix, so that the CLI tells them from crashes by type alone.

A `FgslamError` means bad input: a config key or value, a file, a folder, a flag. Its message is one line
naming the key, file or flag and what was expected; `fgslam` prints it and exits with status 2. Any other
exception is a crash (status 1, the traceback in the run's run.log). `ConfigError` and `UsageError` are here,
since modules of every layer raise them (also `fgslam.config.ConfigError`, `fgslam.arguments.UsageError`); the
others live beside what they guard (`fgslam.data.DatasetError`, `fgslam.rundir.RunDirError`,
`fgslam.batch.SpecError`, `fgslam.plugins.PluginError`). They stay ValueError / RuntimeError /
FileNotFoundError too, for callers that catch those.
"""


class FgslamError(Exception):
    """Bad input a user can fix (the message names it and says what was expected)."""


class ConfigError(FgslamError, ValueError):
    """A config file, key or value that does not fit the schema or its settings (the message names the key).
    Also `fgslam.config.ConfigError`."""


class UsageError(FgslamError, ValueError):
    """A flag or value the command cannot use. Also `fgslam.arguments.UsageError`."""


class MissingFileError(FgslamError, FileNotFoundError):
    """A file or folder that a key, flag or argument names and that is not there."""


def first_line(error: BaseException) -> str:
    """The first line of a library's error message (its type when it has none), to quote inside one of ours."""
    return (str(error).splitlines() or [type(error).__name__])[0]


def one_line(error: BaseException) -> str:
    """An error as one line of a message or a record: its type and its text with the line breaks folded."""
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__
