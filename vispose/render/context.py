"""OpenGL contexts and shader programs for the renderer.

``create_headless_context`` makes an offscreen context through EGL (Mesa llvmpipe works without
a GPU or display). Shaders live in ``shaders/*.glsl`` and are loaded by name; a line
``#include "camera.glsl"`` is replaced by that file, and ``defines`` are inserted after the
``#version`` line.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import moderngl

from vispose.errors import VisposeError
from vispose.resources import shader_source

#: The renderer's exact path subdivides triangles in tessellation shaders (OpenGL 4.1).
REQUIRED_GL = 410

_INSTALL_HINT = "install the Mesa EGL/GL drivers, e.g. on Debian/Ubuntu: apt install libegl1 libgl1-mesa-dri"
_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.MULTILINE)


def create_headless_context() -> moderngl.Context:
    """A standalone (offscreen) OpenGL context through EGL.

    Raises :class:`VisposeError` naming the system libraries to install when no OpenGL 3.3
    context can be made, or when the driver lacks OpenGL 4.1 (tessellation) for the renderer.
    """
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)  # type: ignore[arg-type]
    except Exception as exc:
        raise VisposeError(
            f"could not create an OpenGL 3.3 context through EGL ({type(exc).__name__}: {exc})",
            hint=_INSTALL_HINT,
        ) from None
    check_context(ctx)
    return ctx


def check_context(ctx: moderngl.Context) -> None:
    """Raise :class:`VisposeError` unless ``ctx`` offers OpenGL 4.1 (tessellation shaders)."""
    if ctx.version_code < REQUIRED_GL:
        renderer = ctx.info.get("GL_RENDERER", "unknown")
        raise VisposeError(
            f"the OpenGL context is version {ctx.version_code / 100:.1f} ({renderer}); the fisheye renderer needs 4.1",
            hint=_INSTALL_HINT + " (Mesa llvmpipe offers 4.5), or request a 4.1 core profile for the window",
        )


def _expand(name: str, seen: tuple[str, ...] = ()) -> str:
    if name in seen:
        raise VisposeError(f"shader include cycle: {' -> '.join((*seen, name))}", hint="fix the #include lines")
    text = shader_source(name)
    return _INCLUDE.sub(lambda m: _expand(m.group(1), (*seen, name)), text)


def shader_text(name: str, defines: Sequence[str] = ()) -> str:
    """Source of ``shaders/<name>`` with includes expanded and ``#define``s after ``#version``."""
    text = _expand(name)
    if not defines:
        return text
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if line.strip().startswith("#version"):
            extra = [f"#define {d}" for d in defines]
            return "\n".join(lines[: i + 1] + extra + lines[i + 1 :])
    raise VisposeError("shader lacks a #version line", path=name)


_PROGRAMS: dict[tuple[int, tuple[Any, ...]], moderngl.Program] = {}


def program(
    ctx: moderngl.Context,
    vertex: str,
    fragment: str | None = None,
    *,
    tess_control: str | None = None,
    tess_evaluation: str | None = None,
    defines: Sequence[str] = (),
    varyings: Sequence[str] = (),
) -> moderngl.Program:
    """Compile (once per context) a program from shader file names."""
    key = (id(ctx), (vertex, fragment, tess_control, tess_evaluation, tuple(defines), tuple(varyings)))
    prog = _PROGRAMS.get(key)
    if prog is not None and prog.ctx is ctx:
        return prog

    def src(name: str | None) -> str | None:
        return None if name is None else shader_text(name, defines)

    try:
        prog = ctx.program(
            vertex_shader=src(vertex),
            fragment_shader=src(fragment),
            tess_control_shader=src(tess_control),
            tess_evaluation_shader=src(tess_evaluation),
            varyings=tuple(varyings),
        )
    except moderngl.Error as exc:
        raise VisposeError(
            f"shader compilation failed: {exc}", path=vertex, hint="the shaders/ folder is damaged"
        ) from None
    _PROGRAMS[key] = prog
    return prog


def set_uniforms(prog: moderngl.Program, values: dict[str, Any]) -> None:
    """Set the uniforms ``prog`` uses (the compiler drops unused ones; those are skipped)."""
    for name, value in values.items():
        if name in prog:
            prog[name].value = value  # type: ignore[union-attr]
