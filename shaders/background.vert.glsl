#version 410 core
// A quad covering the viewport (drawn as a 4-vertex triangle strip, no vertex buffer) with the
// background's texture coordinates interpolated from its corners: a plain textured rectangle,
// which software rasterizers draw faster than coordinates computed per fragment.
// FLIP puts image row 0 at the top of the viewport.
out vec2 v_uv;

void main() {
    vec2 p = vec2(float(gl_VertexID & 1), float((gl_VertexID >> 1) & 1));
#ifdef FLIP
    v_uv = vec2(p.x, 1.0 - p.y);
#else
    v_uv = p;
#endif
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
