"""Import Open3D (``open3d-cpu``) so that it works on a fresh, headless machine.

The ``open3d`` and ``open3d-cpu`` 0.20 wheels link against ``libusb-1.0.so.0`` (for the
RealSense support compiled in), which a fresh Debian or Ubuntu image does not have: a plain
``import open3d`` then fails with ``ImportError: libusb-1.0.so.0: cannot open shared object
file``. The ``grasp`` extra installs ``libusb-package``, a wheel that ships ``libusb-1.0.so``;
``open3d()`` loads that library into the process with ``RTLD_GLOBAL`` *before* importing
Open3D, so the dynamic linker finds the symbols already loaded and no system package is needed.
A system libusb (``apt-get install libusb-1.0-0``) works too, with or without the preload.

Use ``open3d()`` (cached; the first call takes about 0.6 s) rather than ``import open3d``
anywhere in ipalm. It raises an ``ImportError`` naming the ``grasp`` extra when Open3D is not
installed or still does not load. Open3D has no type stubs: the module is returned as a
``types.ModuleType``, whose attributes mypy treats as ``Any``.
"""

from __future__ import annotations

import ctypes
import importlib
import os
from functools import cache
from types import ModuleType

__all__ = ["INSTALL_HINT", "open3d", "preload_libusb"]

INSTALL_HINT = (
    "install the grasp extra: pip install -e '.[grasp]' in a clone of ipalm"
    " (open3d-cpu, libusb-package)"
)


def preload_libusb() -> str | None:
    """Load ``libusb-package``'s ``libusb-1.0.so`` with ``RTLD_GLOBAL``; its path, or None.

    None when ``libusb-package`` is not installed, has no library for this platform, or the
    library does not load (a system libusb may still be there: Open3D's import will tell).
    """
    try:
        package = importlib.import_module("libusb_package")
    except ImportError:
        return None
    try:
        path = package.get_library_path()
    except (OSError, RuntimeError, AttributeError):
        return None
    if path is None:
        return None
    name = os.fspath(path)
    try:
        ctypes.CDLL(name, mode=ctypes.RTLD_GLOBAL)
    except OSError:
        return None
    return str(name)


@cache
def open3d() -> ModuleType:
    """The ``open3d`` module, imported after preloading libusb (see the module docstring).

    Also lowers Open3D's console verbosity to errors (its RANSAC and DBSCAN calls otherwise
    print progress). Raises ``ImportError`` naming the ``grasp`` extra when it cannot be loaded.
    """
    preload_libusb()
    try:
        module = importlib.import_module("open3d")
    except ImportError as exc:
        raise ImportError(f"Open3D could not be imported ({exc}); {INSTALL_HINT}") from exc
    utility = getattr(module, "utility", None)
    if utility is not None and hasattr(utility, "set_verbosity_level"):
        utility.set_verbosity_level(utility.VerbosityLevel.Error)
    return module
