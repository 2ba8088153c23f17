"""imgui's glfw backend, adapted to the annotator's window.

Two changes to imgui-bundle's :class:`GlfwRenderer`:

* mouse positions are taken even when the window has no keyboard focus (a window under Xvfb
  without a window manager never gets it);
* draw commands that show one of the scene's opaque textures (the viewport's frame and
  composite, the focus view, the thumbnails: every pixel has alpha 1, and the panels draw
  them untinted) are drawn without blending. Blending reads the framebuffer back for every pixel, which on a software
  rasterizer (Mesa llvmpipe) doubles the cost of the largest quads of a frame; the pixels are
  the same either way (``src * 1 + dst * 0``).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Collection
from typing import Any

from imgui_bundle import imgui
from imgui_bundle.python_backends.glfw_backend import GlfwRenderer
from imgui_bundle.python_backends.opengl_base_backend import get_common_gl_state, restore_common_gl_state


def _ortho(width: float, height: float) -> Any:
    """Column-major projection of imgui's display rectangle (origin top left) to clip space."""
    m = (2.0 / width, 0.0, 0.0, 0.0, 0.0, -2.0 / height, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, 1.0, 0.0, 1.0)
    return (ctypes.c_float * 16)(*m)


class AnnotatorRenderer(GlfwRenderer):  # type: ignore[misc]
    """:class:`GlfwRenderer` with focus-free mouse input and opaque textures drawn unblended."""

    def __init__(self, window: Any, opaque_textures: Callable[[], Collection[int]]) -> None:
        super().__init__(window)
        #: GL names of the textures that are opaque now (asked once per frame)
        self.opaque_textures = opaque_textures

    def mouse_callback(self, window: Any, x: float, y: float) -> None:
        self.io.add_mouse_pos_event(x, y)

    def render(self, draw_data: imgui.ImDrawData) -> None:
        import OpenGL.GL as gl

        io = self.io
        scale = io.display_framebuffer_scale
        fb_w, fb_h = int(io.display_size.x * scale.x), int(io.display_size.y * scale.y)
        self._update_textures()
        if fb_w <= 0 or fb_h <= 0:
            return
        draw_data.scale_clip_rects(scale)
        saved = get_common_gl_state()
        saved_bindings = [
            gl.glGetIntegerv(name)
            for name in (
                gl.GL_CURRENT_PROGRAM,
                gl.GL_ACTIVE_TEXTURE,
                gl.GL_ARRAY_BUFFER_BINDING,
                gl.GL_VERTEX_ARRAY_BINDING,
            )
        ]
        gl.glEnable(gl.GL_BLEND)
        gl.glBlendEquation(gl.GL_FUNC_ADD)
        gl.glBlendFunc(gl.GL_SRC_ALPHA, gl.GL_ONE_MINUS_SRC_ALPHA)
        gl.glDisable(gl.GL_CULL_FACE)
        gl.glDisable(gl.GL_DEPTH_TEST)
        gl.glEnable(gl.GL_SCISSOR_TEST)
        gl.glActiveTexture(gl.GL_TEXTURE0)
        gl.glPolygonMode(gl.GL_FRONT_AND_BACK, gl.GL_FILL)
        gl.glViewport(0, 0, fb_w, fb_h)
        gl.glUseProgram(self._shader_handle)
        gl.glUniform1i(self._attrib_location_tex, 0)
        gl.glUniformMatrix4fv(self._attrib_proj_mtx, 1, gl.GL_FALSE, _ortho(io.display_size.x, io.display_size.y))
        gl.glBindVertexArray(self._vao_handle)
        index_type = gl.GL_UNSIGNED_SHORT if imgui.INDEX_SIZE == 2 else gl.GL_UNSIGNED_INT
        opaque = set(self.opaque_textures())
        blending = True
        for cmd_list in draw_data.cmd_lists:
            for target, handle, data, item in (
                (gl.GL_ARRAY_BUFFER, self._vbo_handle, cmd_list.vtx_buffer, imgui.VERTEX_SIZE),
                (gl.GL_ELEMENT_ARRAY_BUFFER, self._elements_handle, cmd_list.idx_buffer, imgui.INDEX_SIZE),
            ):
                gl.glBindBuffer(target, handle)
                gl.glBufferData(target, data.size() * item, ctypes.c_void_p(data.data_address()), gl.GL_STREAM_DRAW)
            for cmd in cmd_list.cmd_buffer:
                texture = cmd.tex_ref.get_tex_id()
                blend = texture not in opaque
                if blend != blending:
                    (gl.glEnable if blend else gl.glDisable)(gl.GL_BLEND)
                    blending = blend
                gl.glBindTexture(gl.GL_TEXTURE_2D, texture)
                x0, y0, x1, y1 = cmd.clip_rect
                gl.glScissor(int(x0), int(fb_h - y1), int(x1 - x0), int(y1 - y0))
                gl.glDrawElements(
                    gl.GL_TRIANGLES, cmd.elem_count, index_type, ctypes.c_void_p(cmd.idx_offset * imgui.INDEX_SIZE)
                )
        restore_common_gl_state(saved)
        program, active, array_buffer, vertex_array = saved_bindings
        gl.glUseProgram(program)
        gl.glActiveTexture(active)
        gl.glBindVertexArray(vertex_array)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, array_buffer)


__all__ = ["AnnotatorRenderer"]
