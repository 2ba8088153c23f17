#version 410 core
// Per mesh vertex, for an undistorted pinhole camera (LINEAR_CAMERA: the focus view's and the
// depth strip's virtual cameras). Its image of a straight edge is straight, so nothing is
// subdivided (the tessellation stages of the general path, mesh.tesc.glsl and mesh.tese.glsl,
// are skipped: on a software rasterizer they cost more than the pixels). The vertex goes to
// clip space with w = depth (cam_linear_clip) and the rasterizer interpolates the outputs
// perspective-correctly, so t_pos_cam is the exact camera-frame point of each fragment.
// The fragment shader is mesh.frag.glsl, as for the subdivided path.
#include "camera.glsl"

uniform mat4 u_cam_T_obj;
uniform mat3 u_cam_R_obj;  // normal matrix (inverse transpose of the rotation part)
uniform vec2 u_size_px;
uniform float u_near;
uniform float u_far;

in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in vec4 in_color;
in float in_edges;  // the face's edge bits, on each of its three (unindexed) vertices

smooth out vec3 t_pos_cam;
smooth out vec3 t_normal;
smooth out vec2 t_uv;
smooth out vec4 t_color;
smooth out vec3 t_bary;
flat out uint t_edges;

void main() {
    vec3 p = (u_cam_T_obj * vec4(in_position, 1.0)).xyz;
    gl_Position = cam_linear_clip(p, u_size_px, u_near, u_far);
    t_pos_cam = p;
    t_normal = u_cam_R_obj * in_normal;
    t_uv = in_uv;
    t_color = in_color;
    int corner = gl_VertexID % 3;  // faces are stored unindexed: vertices 3f .. 3f + 2
    t_bary = vec3(corner == 0, corner == 1, corner == 2);
    t_edges = uint(in_edges + 0.5);
}
