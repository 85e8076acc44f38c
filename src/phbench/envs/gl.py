"""OpenGL backend selection for offscreen MuJoCo rendering.

dm_control and mujoco read `MUJOCO_GL` once, when first imported (`import mujoco`, or
`dm_control._render` through `import dm_control.suite`), and load the backend's GL libraries at
that moment (dm_control's EGL backend even opens its display). So the
variable must be set before any dm_control import, and a missing GL library shows up as an
import error deep inside dm_control. `ensure_gl` sets the default and turns both an import
failure and a failed first render into one `RuntimeError` that names the fix.
"""

from __future__ import annotations

import os

DEFAULT_BACKEND = "egl"  # headless: GPU driver on a GPU host, Mesa llvmpipe on a CPU host

_FIX = (
    "Install Mesa's EGL and DRI drivers (Debian/Ubuntu: `apt-get install libegl1 libgl1-mesa-dri`) "
    "or pick another backend with MUJOCO_GL=osmesa (software, needs libosmesa6) or "
    "MUJOCO_GL=glfw (needs a display)."
)


def gl_error(cause: BaseException | str) -> RuntimeError:
    """The one error raised when no frame can be rendered, naming the backend and the fix."""
    backend = os.environ.get("MUJOCO_GL", "<unset>")
    return RuntimeError(
        f"MuJoCo offscreen rendering failed with MUJOCO_GL={backend!r} ({cause}). {_FIX}"
    )


def ensure_gl() -> str:
    """Select the GL backend (default `egl`) and import mujoco and dm_control's renderer with it.

    Returns:
        The backend name in effect (the value of `MUJOCO_GL`).

    Raises:
        RuntimeError: if the backend cannot be loaded.
    """
    backend = os.environ.setdefault("MUJOCO_GL", DEFAULT_BACKEND)
    try:
        # Both read MUJOCO_GL at import and load the backend's libraries right then.
        import mujoco  # noqa: F401
        from dm_control import _render  # noqa: F401
    except (ImportError, OSError, RuntimeError, AttributeError) as err:
        # AttributeError: PyOpenGL raises it when libEGL loads but lacks a needed entry point.
        raise gl_error(f"{type(err).__name__}: {err}") from err
    return backend
