"""Process-level set-up that must happen before jax or open3d is first imported.

Two facts measured on the project's CPU machines (PAPER_NOTES §6):

* XLA's CPU fusion emitters make MJX kinematics ~300x slower and its compiles minutes long
  with jax >= 0.7; ``--xla_cpu_use_fusion_emitters=false`` restores the expected speed. The
  flag is read once, when jax initialises its CPU backend, so it is set here, on import of
  ``vger_jax``, unless the user already chose a value.
* open3d's Linux wheels link ``libusb-1.0.so.0``, which a fresh machine lacks. The
  ``libusb-package`` wheel ships that library; loading it with ``RTLD_GLOBAL`` before open3d
  lets open3d import without any system package.
"""

from __future__ import annotations

import ctypes
import os
import sys
import warnings

CPU_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _jaxlib_knows_the_flag() -> bool:
    # jaxlib 0.11 removed the flag, and XLA aborts the process on an unknown flag.
    try:
        from importlib.metadata import version

        major, minor = (int(p) for p in version("jaxlib").split(".")[:2])
    except Exception:
        return False
    return (major, minor) < (0, 11)


def configure_xla_flags() -> bool:
    """Adds the CPU XLA flag to ``XLA_FLAGS`` unless set or unknown to the installed jaxlib;
    returns whether it is in effect."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in flags:
        if not _jaxlib_knows_the_flag():
            return False
        os.environ["XLA_FLAGS"] = (flags + " " + CPU_XLA_FLAG).strip()
        if "jax" in sys.modules and _jax_backends_initialised():
            warnings.warn(
                "jax was initialised before vger_jax was imported, so XLA_FLAGS="
                f"{CPU_XLA_FLAG} came too late for this process; MJX on the CPU will be slow. "
                "Import vger_jax first, or export the flag before starting Python.",
                RuntimeWarning,
                stacklevel=3,
            )
            return False
    return True


def _jax_backends_initialised() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # private API moved: assume the worst, only a warning depends on it
        return True


_OPEN3D = None


def import_open3d():
    """Imports open3d, first loading the libusb its Linux wheels need. Raises ImportError
    with the fix when open3d is missing or still cannot load."""
    global _OPEN3D
    if _OPEN3D is not None:
        return _OPEN3D
    if sys.platform.startswith("linux"):
        try:
            import libusb_package

            path = libusb_package.get_library_path()
            if path is not None:
                ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        except (ImportError, OSError):
            pass  # fall through: a system libusb may still be there
    try:
        import open3d
    except ImportError as err:
        raise ImportError(
            f"open3d could not be imported ({err}). Install the project's dependencies with "
            "`pip install -e .`; on Linux they include `libusb-package`, which supplies the "
            "libusb-1.0 that open3d loads."
        ) from err
    _OPEN3D = open3d
    return open3d
