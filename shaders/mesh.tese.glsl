#version 410 core
// Each generated vertex is interpolated on the flat 3-D triangle (camera frame) and projected
// through the camera model (camera.glsl).
layout(triangles, equal_spacing, ccw) in;

#include "camera.glsl"

uniform vec2 u_size_px;
patch in uint c_edges;  // bit i: edge (v_i, v_i+1) is an edge of the mesh as loaded

in vec3 c_position[];
in vec3 c_normal[];
in vec2 c_uv[];
in vec4 c_color[];

noperspective out vec3 t_pos_cam;
noperspective out float t_angle;
noperspective out vec3 t_normal;
noperspective out vec2 t_uv;
noperspective out vec4 t_color;
noperspective out vec3 t_bary;
flat out uint t_edges;

void main() {
    vec3 b = gl_TessCoord;
    vec3 p = b.x * c_position[0] + b.y * c_position[1] + b.z * c_position[2];
    vec2 uv = cam_project_raster(p, t_angle);
    gl_Position = vec4(cam_pixel_to_ndc(uv, u_size_px, 1.0), 0.0, 1.0);
    t_pos_cam = p;
    t_normal = b.x * c_normal[0] + b.y * c_normal[1] + b.z * c_normal[2];
    t_uv = b.x * c_uv[0] + b.y * c_uv[1] + b.z * c_uv[2];
    t_color = b.x * c_color[0] + b.y * c_color[1] + b.z * c_color[2];
    t_bary = b;
    t_edges = c_edges;
}
