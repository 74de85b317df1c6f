"""Headless OpenGL for MuJoCo rendering: EGL first, OSMesa as the fallback."""

from __future__ import annotations

import importlib
import logging
import os

from skyscout.errors import SimulationError

log = logging.getLogger(__name__)
_BACKENDS = ("egl", "osmesa")


def create_gl_context(width: int, height: int, preferred: str = "egl"):
    """A current offscreen GL context of at least ``width`` x ``height``; raises SimulationError if none works."""
    order = [preferred] + [b for b in _BACKENDS if b != preferred]
    failures = []
    for backend in order:
        os.environ.setdefault("MUJOCO_GL", backend)
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
        if os.environ["PYOPENGL_PLATFORM"] != backend:
            failures.append(f"{backend}: PyOpenGL already initialised for {os.environ['PYOPENGL_PLATFORM']}")
            continue
        try:
            module = importlib.import_module(f"mujoco.{backend}")
            ctx = module.GLContext(width, height)
            ctx.make_current()
            log.debug("rendering with %s", backend)
            return ctx
        except Exception as exc:  # noqa: BLE001 - any failure means: try the next back end
            failures.append(f"{backend}: {exc}")
            os.environ.pop("PYOPENGL_PLATFORM", None)
            os.environ.pop("MUJOCO_GL", None)
    raise SimulationError(
        "no headless OpenGL back end works (" + "; ".join(failures) + "); install Mesa EGL: "
        "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0"
    )
