"""Process-level set-up that must happen before jax or open3d is first imported.

Two facts measured on the project's CPU machines (PAPER_NOTES §6, BENCHMARKS.md "CPU policy"):

* XLA's CPU fusion emitters make MJX kinematics pathologically slow with jax >= 0.7 (still at
  jax/jaxlib 0.10.2: Panda whole-arm rollouts at 7-57 arm-steps/s with first calls of 40-130 s,
  against thousands with the flag); ``--xla_cpu_use_fusion_emitters=false`` restores the
  expected speed. The same flag makes the SIREN policy ~1.5x slower. So it is set only in
  processes that run the arm: ``configure_xla_flags(arm=True)`` is called when
  an arm model is loaded or MJX imported (``vger_jax.arm.load_arm``, ``import_mjx``), on import
  of the ``vger arm`` command, and by ``run_pipeline`` with the arm stage, which is in time
  whenever that happens before jax initialises its CPU backend (the flag is read once, then);
  otherwise a warning says how to get it. ``import vger_jax`` alone no longer sets it.
* On an NVIDIA GPU, XLA's Triton GEMMs cost compile time and no speed for this project's
  float32 highest-precision matmuls (one H100, jax 0.11.2, BENCHMARKS.md "cuBLAS GEMMs"): with
  every GEMM on cuBLAS (``--xla_gpu_enable_triton_gemm=false``) the paper-recipe UDF fit compiles
  in 1.1 s instead of 12.4 s at the same speed, the Panda arm in 10.1 s instead of 16.6 s, and the
  policy runs 0-8 % faster. So ``import vger_jax`` adds that flag (``GPU_XLA_FLAG``) unless the
  user chose a value for it (e.g. ``XLA_FLAGS=--xla_gpu_enable_triton_gemm=true``, which multi-pass
  dot algorithms such as 3-pass TF32 want: they run 1.7-2.8x slower on cuBLAS) or jax's backend is
  already initialised (then it is too late and nothing changes). The CPU ignores it.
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
GPU_XLA_FLAG = "--xla_gpu_enable_triton_gemm=false"


def configure_gpu_gemm_flag() -> bool:
    """Adds ``GPU_XLA_FLAG`` to ``XLA_FLAGS`` (see the module docstring) unless the user chose a
    value for it or jax's backend is already initialised; returns whether it is in effect."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_gpu_enable_triton_gemm" in flags:
        return GPU_XLA_FLAG in flags.split()
    if "jax" in sys.modules and _jax_backends_initialised():
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + GPU_XLA_FLAG).strip()
    return True


def _jaxlib_knows_the_flag() -> bool:
    # jaxlib 0.11 removed the flag, and XLA aborts the process on an unknown flag.
    try:
        from importlib.metadata import version

        major, minor = (int(p) for p in version("jaxlib").split(".")[:2])
    except Exception:
        return False
    return (major, minor) < (0, 11)


def configure_xla_flags(arm: bool = False) -> bool:
    """Returns whether the MJX flag (``CPU_XLA_FLAG``) is in effect for this process.

    ``arm=False`` (``import vger_jax``): changes nothing. ``arm=True`` (the arm stage): adds the
    flag to ``XLA_FLAGS`` unless the user chose a value for it or the installed jaxlib does not
    know it (jaxlib >= 0.11 aborts on it); if jax's backend is already initialised the flag
    comes too late for this process, and a RuntimeWarning says so.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags:
        return CPU_XLA_FLAG in flags.split()
    if not arm or not _jaxlib_knows_the_flag():
        return False
    if "jax" in sys.modules and _jax_backends_initialised():
        warnings.warn(
            "jax initialised its backend before the arm model was loaded, so XLA_FLAGS="
            f"{CPU_XLA_FLAG} comes too late for this process and MJX on the CPU will be very slow. "
            "Load the arm (vger_jax.arm.load_arm) before any jax computation, run it in its own process "
            "(`vger arm`), or export the flag before starting Python.",
            RuntimeWarning,
            stacklevel=3,
        )
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + CPU_XLA_FLAG).strip()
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
