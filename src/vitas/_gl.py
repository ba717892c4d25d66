"""Offscreen OpenGL backend selection for MuJoCo rendering (runs before ``import mujoco``).

``configure_offscreen_gl()`` keeps a user's ``MUJOCO_GL``; otherwise it picks "egl" when an EGL
display can be initialised without a screen (probed with ctypes, no mujoco import), else "osmesa"
when libOSMesa loads, and sets ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM``. It never raises: when
neither works it leaves the variables alone and ``create_renderer`` raises a clear error.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

GL_HINT = (
    "offscreen rendering needs EGL or OSMesa: `apt-get install libegl1 libosmesa6` "
    "(and libgl1-mesa-dri for software EGL), or set MUJOCO_GL to a working backend; "
    "render_camera=False runs the tasks without a camera"
)
_EGL_PLATFORM_DEVICE_EXT = 0x313F


def _load(names: list[str]) -> ctypes.CDLL | None:
    for name in names:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def probe_egl() -> bool:
    """True when libEGL loads and an EGL display (device platform or default) initialises."""
    lib = _load(["libEGL.so.1", "libEGL.so", ctypes.util.find_library("EGL") or "libEGL.so.1"])
    if lib is None:
        return False
    try:
        lib.eglGetProcAddress.restype = ctypes.c_void_p
        lib.eglGetProcAddress.argtypes = [ctypes.c_char_p]
        lib.eglGetDisplay.restype = ctypes.c_void_p
        lib.eglGetDisplay.argtypes = [ctypes.c_void_p]
        lib.eglInitialize.restype = ctypes.c_uint
        lib.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        displays = []
        # Device platform first (what MuJoCo's EGL backend uses), then the default display.
        qd = lib.eglGetProcAddress(b"eglQueryDevicesEXT")
        gpd = lib.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
        if qd and gpd:
            query = ctypes.CFUNCTYPE(
                ctypes.c_uint,
                ctypes.c_int,
                ctypes.POINTER(ctypes.c_void_p),
                ctypes.POINTER(ctypes.c_int),
            )(qd)
            get_display = ctypes.CFUNCTYPE(
                ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p
            )(gpd)
            devices = (ctypes.c_void_p * 8)()
            n = ctypes.c_int(0)
            if query(8, devices, ctypes.byref(n)):
                for i in range(n.value):
                    dpy = get_display(_EGL_PLATFORM_DEVICE_EXT, devices[i], None)
                    if dpy:
                        displays.append(dpy)
        default = lib.eglGetDisplay(None)
        if default:
            displays.append(default)
        for dpy in displays:
            major, minor = ctypes.c_int(0), ctypes.c_int(0)
            # No eglTerminate: EGL displays are process-wide, and terminating one would also
            # terminate it under a MuJoCo renderer that already uses it.
            if lib.eglInitialize(dpy, ctypes.byref(major), ctypes.byref(minor)):
                return True
    except Exception:  # noqa: BLE001 -- a probe must never raise
        return False
    return False


def probe_osmesa() -> bool:
    """True when libOSMesa loads."""
    return _load(["libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"]) is not None


def configure_offscreen_gl() -> str:
    """Choose the offscreen GL backend; returns "egl", "osmesa", the user's choice, or "" if none.

    Also sets ``LP_NUM_THREADS=0`` unless the user set it: Mesa's software rasteriser (llvmpipe,
    what EGL/OSMesa use without a GPU) then draws in the calling thread instead of handing each
    64x64 frame to a pool of render threads. The hand-off costs more than it saves at these image
    sizes (insertion with camera + touch: 785 -> 993 steps/s on 2 cores, docs/benchmarks.md) and
    the pool competes with simulator worker processes. Hardware GL drivers ignore the variable.
    """
    os.environ.setdefault("LP_NUM_THREADS", "0")
    current = os.environ.get("MUJOCO_GL")
    if current:
        return current
    try:
        choice = "egl" if probe_egl() else ("osmesa" if probe_osmesa() else "")
    except Exception:  # noqa: BLE001
        choice = ""
    if choice:
        os.environ["MUJOCO_GL"] = choice
        os.environ.setdefault("PYOPENGL_PLATFORM", choice)
    return choice


def create_renderer(model, height: int, width: int):
    """``mujoco.Renderer(model, height, width)`` with a clear error when offscreen GL is missing."""
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:
        raise RuntimeError(
            f"could not create a MuJoCo renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {e}; "
            + GL_HINT
        ) from e
