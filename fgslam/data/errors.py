"""The one error type for bad dataset input, so the CLI can print it as a single line."""
from fgslam.errors import FgslamError


class DatasetError(FgslamError, ValueError):
    """Bad or missing dataset input; the message is one line naming the path or config key."""
