"""locbench: camera localizers measured side by side."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("locbench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

# The public interface a plug-in needs, importable as `from locbench import ...`.
from locbench.geometry import Pose  # noqa: E402
from locbench.localizer import Localizer, Prediction, RunContext  # noqa: E402

__all__ = ["Localizer", "Pose", "Prediction", "RunContext", "__version__"]
