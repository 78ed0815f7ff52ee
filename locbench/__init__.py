"""locbench: camera localizers measured side by side."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("locbench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
