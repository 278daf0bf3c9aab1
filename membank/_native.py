"""Native-library fixes that must run before some third-party imports."""

from __future__ import annotations

import ctypes
import functools


@functools.cache
def preload_libusb() -> None:
    """Make ``libusb-1.0.so.0`` loadable before ``import open3d``, which links it.

    Slim Linux images lack the system library; the ``libusb-package`` wheel ships one, and loading it
    globally lets open3d's own ``dlopen`` find it. Where the system has it, nothing changes.
    """
    try:
        ctypes.CDLL("libusb-1.0.so.0")
        return
    except OSError:
        pass
    try:
        import libusb_package
    except ImportError as exc:
        raise ImportError(
            "open3d needs libusb-1.0.so.0: `pip install libusb-package` or `apt-get install libusb-1.0-0`"
        ) from exc
    ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)


def import_open3d():
    """``import open3d`` with libusb preloaded; use this instead of importing open3d directly."""
    preload_libusb()
    import open3d

    return open3d
