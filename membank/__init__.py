"""membank: gesture-conditioned affordance memory banks mined from hand–object interaction video."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("membank")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
