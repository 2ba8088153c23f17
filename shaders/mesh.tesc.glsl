#version 410 core
// Adaptive subdivision. The image of a straight edge is a curve; cut into n equal pieces, each
// chord strays from it by about s / n^2, where s is how far the projected 3-D midpoint lies
// from the chord of the projected end points. So n = sqrt(s / tolerance), and at least
// angle / u_tess_step (pieces spanning at most u_tess_step radians, for edges whose
// curvature varies along them). Levels depend only on the edge's two end points (symmetric
// in them), so neighbouring triangles cut a shared edge identically (no cracks).
layout(vertices = 3) out;

#include "camera.glsl"

uniform float u_tess_step;
uniform float u_tess_tolerance_px;
uniform float u_tess_along_px;
uniform float u_tess_inner_ratio;
uniform float u_cull_back;  // +1: skip triangles facing away (closed meshes), -1: mirrored, 0: keep all

in vec3 v_position[];
in vec2 v_pixel[];
in float v_angle[];
in vec3 v_normal[];
in vec2 v_uv[];
in vec4 v_color[];
in float v_edges[];

out vec3 c_position[];
out vec3 c_normal[];
out vec2 c_uv[];
out vec4 c_color[];
patch out uint c_edges;

float edge_level(int i, int j) {
    vec3 a = v_position[i];
    vec3 b = v_position[j];
    float angle = atan(length(cross(a, b)), dot(a, b));
    float unused;
    vec2 um = cam_project_raster(0.5 * (a + b), unused);
    vec2 chord = v_pixel[j] - v_pixel[i];
    vec2 d = um - 0.5 * (v_pixel[i] + v_pixel[j]);
    float len = length(chord);
    // across the chord: the edge's image bends (silhouettes, u_tess_tolerance_px); along it:
    // the points are spaced unevenly (only attribute interpolation, u_tess_along_px)
    float across = len > 1e-6 ? abs(d.x * chord.y - d.y * chord.x) / len : length(d);
    float along = len > 1e-6 ? abs(dot(d, chord)) / len : 0.0;
    float n = max(max(sqrt(across / u_tess_tolerance_px), sqrt(along / u_tess_along_px)), angle / u_tess_step);
    return clamp(ceil(n), 1.0, 64.0);
}

void main() {
    c_position[gl_InvocationID] = v_position[gl_InvocationID];
    c_normal[gl_InvocationID] = v_normal[gl_InvocationID];
    c_uv[gl_InvocationID] = v_uv[gl_InvocationID];
    c_color[gl_InvocationID] = v_color[gl_InvocationID];
    if (gl_InvocationID == 0) {
        c_edges = uint(v_edges[0] + 0.5);
        // Cull patches that cannot reach the field of view. For max_angle >= 90 deg the region
        // outside it is a convex cone, so a triangle with all corners in it lies inside it;
        // for narrower views the half-space z <= 0 is used instead.
        bool outside;
        if (u_cam_max_angle >= 1.5707963) {
            outside = v_angle[0] > u_cam_max_angle && v_angle[1] > u_cam_max_angle && v_angle[2] > u_cam_max_angle;
        } else {
            outside = v_position[0].z <= 0.0 && v_position[1].z <= 0.0 && v_position[2].z <= 0.0;
        }
        // back faces of closed meshes: the camera (origin) lies behind the triangle's plane;
        // exact in 3-D, whatever the projection
        vec3 n = cross(v_position[1] - v_position[0], v_position[2] - v_position[0]);
        outside = outside || u_cull_back * dot(n, v_position[0]) > 0.0;
        if (outside) {
            gl_TessLevelOuter[0] = 0.0;
            gl_TessLevelOuter[1] = 0.0;
            gl_TessLevelOuter[2] = 0.0;
            gl_TessLevelInner[0] = 0.0;
        } else {
            // triangle domain: outer[0] is the edge u = 0 (v1-v2), outer[1] v = 0 (v2-v0), outer[2] w = 0 (v0-v1)
            float l0 = edge_level(1, 2);
            float l1 = edge_level(2, 0);
            float l2 = edge_level(0, 1);
            gl_TessLevelOuter[0] = l0;
            gl_TessLevelOuter[1] = l1;
            gl_TessLevelOuter[2] = l2;
            gl_TessLevelInner[0] = max(2.0, ceil(max(l0, max(l1, l2)) * u_tess_inner_ratio));
        }
    }
}
