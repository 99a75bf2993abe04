"""Pick MuJoCo's headless OpenGL backend and import dm_control with it.

mujoco and dm_control read MUJOCO_GL once, when first imported, so the choice is made here, just
before that import, and nowhere else: importing a harness module that does not use MuJoCo leaves
the environment alone.
"""

import ctypes.util
import os
import sys

CANDIDATES = (("egl", "EGL"), ("osmesa", "OSMesa"))
_chosen_by_us = False


def choose_backend() -> None:
    """Set MUJOCO_GL to egl, else osmesa, where the library exists; keep a user's own choice.

    Where neither is installed MUJOCO_GL stays unset: rendering is then unavailable and
    recordings are 3D-only.
    """
    global _chosen_by_us
    if "MUJOCO_GL" in os.environ:
        return
    for backend, lib in CANDIDATES:
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
            _chosen_by_us = True
            return


def import_suite():
    """`dm_control.suite`, with MUJOCO_GL chosen first, falling back to the next backend if the
    chosen one cannot start.

    A library can be installed yet unusable (libEGL without Mesa's drivers): dm_control then
    fails at import, so try the next backend, and finally none (no rendering), before giving up.
    """
    choose_backend()
    tried = []
    while True:
        try:
            from dm_control import suite
            return suite
        except ImportError as e:
            if not _chosen_by_us or os.environ["MUJOCO_GL"] == "disable":
                raise
            tried.append(f"{os.environ['MUJOCO_GL']}: {e}")
            for name in [m for m in sys.modules if m.split(".")[0] in ("dm_control", "OpenGL")]:
                del sys.modules[name]
            names = [b for b, lib in CANDIDATES if ctypes.util.find_library(lib)]
            rest = names[names.index(os.environ["MUJOCO_GL"]) + 1:] if os.environ["MUJOCO_GL"] in names else []
            backend = rest[0] if rest else "disable"
            os.environ["MUJOCO_GL"] = backend
            if backend == "disable":
                os.environ.pop("PYOPENGL_PLATFORM", None)
            else:
                os.environ["PYOPENGL_PLATFORM"] = backend
