"""
Offscreen rendering with :class:`mujoco.Renderer`, on machines with or without a display.

:class:`mujoco.Renderer`'s OpenGL backend is picked once, by ``import mujoco``, from the
``MUJOCO_GL`` environment variable (``mujoco.rendering.classic.gl_context``; unset means GLFW,
which needs a display). On a headless Linux machine (no ``DISPLAY`` / ``WAYLAND_DISPLAY``) this
module runs ``os.environ.setdefault("MUJOCO_GL", "egl")`` before it imports mujoco, and
:mod:`sb3_ve.envs` imports this module first, so ``import sb3_ve`` before anything imports mujoco
selects EGL (Mesa's EGL renders on the CPU, without a GPU). An explicit ``MUJOCO_GL`` is kept. If
mujoco was imported first (e.g. ``import gymnasium_robotics`` before ``import sb3_ve``) without
``MUJOCO_GL``, :class:`OffscreenCamera` still gets an EGL context on a headless machine
(:func:`headless_gl_backend`); setting ``MUJOCO_GL=egl`` in the shell avoids the question altogether.

* :func:`headless_gl_backend`: the context in which a renderer gets EGL where GLFW cannot work;
* :class:`OffscreenCamera`: a renderer of one fixed camera of a model, configured for speed, that
  is closed at interpreter exit (before MuJoCo's EGL display is terminated) if its owner did not.
"""

from __future__ import annotations

import os
import sys

# headless Linux only: with a display GLFW works, and "egl" is not a valid MUJOCO_GL on macOS / Windows
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

# the imports follow: ``import mujoco`` reads MUJOCO_GL
import atexit
import contextlib
import weakref
from collections.abc import Iterator

import mujoco
import numpy as np

#: renderers not closed yet (weak: a collected renderer closes itself, ``Renderer.__del__``)
_OPEN_RENDERERS: weakref.WeakSet[mujoco.Renderer] = weakref.WeakSet()
_exit_hook_registered = False


def _needs_egl_fallback() -> bool:
    """Whether mujoco chose GLFW (``MUJOCO_GL`` unset when it was imported) on a Linux machine without a display."""
    context = getattr(mujoco, "GLContext", None)
    return (
        sys.platform.startswith("linux")
        and getattr(context, "__module__", "") == "mujoco.glfw"
        and os.environ.get("MUJOCO_GL", "egl").strip().lower() == "egl"  # not an explicit MUJOCO_GL=glfw
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
    )


@contextlib.contextmanager
def headless_gl_backend() -> Iterator[None]:
    """
    Context in which :class:`mujoco.Renderer` gets an EGL context where GLFW cannot work.

    ``import mujoco`` picks its OpenGL backend once, from ``MUJOCO_GL``. When mujoco was imported
    before this module could set ``MUJOCO_GL=egl`` (e.g. by gymnasium-robotics, or pytest's
    conftest) and there is no display, GLFW fails; within this context the renderer's backend module
    (``mujoco.rendering.classic.gl_context``) hands out EGL contexts instead, and is restored after.
    Elsewhere (a display, or an explicit ``MUJOCO_GL``) it changes nothing.
    """
    if not _needs_egl_fallback():
        yield
        return
    from mujoco.egl import GLContext as EGLContext
    from mujoco.rendering.classic import gl_context

    previous = gl_context.GLContext
    gl_context.GLContext = EGLContext
    try:
        yield
    finally:
        gl_context.GLContext = previous


def _close_open_renderers() -> None:
    for renderer in list(_OPEN_RENDERERS):
        renderer.close()


def _close_at_exit(renderer: mujoco.Renderer) -> None:
    """
    Close ``renderer`` at interpreter exit if its owner did not.

    MuJoCo's EGL backend terminates its display in an ``atexit`` hook registered when the first context
    is created; a context freed after that (``Renderer.__del__`` at shutdown) raises an ``EGLError``.
    This module's hook is registered after the first renderer exists, so it runs first (LIFO).
    """
    global _exit_hook_registered
    if not _exit_hook_registered:
        atexit.register(_close_open_renderers)
        _exit_hook_registered = True
    _OPEN_RENDERERS.add(renderer)


class OffscreenCamera:
    """
    Offscreen RGB images of one fixed camera of a MuJoCo model.

    The renderer is configured for speed: no shadows, reflections, skybox or haze (the model's own
    ``vis.quality`` settings, shadow map size and multisampling, are the caller's). Its OpenGL
    context is freed by :meth:`close`, when the camera is garbage collected, or at interpreter exit
    before MuJoCo's EGL display is terminated.

    :param model: the compiled model (its ``vis.global_.offwidth`` / ``offheight`` at least ``size``)
    :param camera: id of the camera in ``model``
    :param size: side of the square images, in pixels
    :param scene_option: which geom and site groups are drawn
    :param owner: name of what renders, for the error raised when no OpenGL context can be made
    :raises RuntimeError: when no offscreen OpenGL context can be made (the message names the fix)
    """

    def __init__(self, model: mujoco.MjModel, camera: int, size: int, scene_option: mujoco.MjvOption, owner: str):
        try:
            with headless_gl_backend():
                renderer = mujoco.Renderer(model, height=size, width=size)
        except (mujoco.FatalError, ImportError, RuntimeError) as error:
            raise RuntimeError(
                f"{owner} cannot render offscreen ({error}). Headless Linux: install EGL (e.g. Mesa's "
                "libegl1) and run with MUJOCO_GL=egl, or MUJOCO_GL=osmesa, set before mujoco is imported."
            ) from error
        scene = renderer.scene
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_HAZE"):
            scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self.camera = camera
        self.scene_option = scene_option
        self._renderer: mujoco.Renderer | None = renderer
        _close_at_exit(renderer)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` freed the renderer."""
        return self._renderer is None

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """
        Image of the camera's view of ``data``.

        :param data: the simulation state to draw
        :return: image (size, size, 3) uint8
        :raises RuntimeError: after :meth:`close`
        """
        if self._renderer is None:
            raise RuntimeError("The camera is closed.")
        self._renderer.update_scene(data, camera=self.camera, scene_option=self.scene_option)
        return self._renderer.render()

    def close(self) -> None:
        """Free the renderer's OpenGL context (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
