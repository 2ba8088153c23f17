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
uniform float u_tess_grazing;    // |cos| of the view angle below which a face counts as edge-on
uniform float u_cull_back;  // +1: skip triangles facing away (closed meshes), -1: mirrored, 0: keep all

in vec3 v_position[];
in vec2 v_pixel[];
in float v_angle[];
in vec3 v_normal[];
in vec2 v_uv[];
in vec4 v_color[];
in float v_edges[];
in vec4 v_opposite[];
in vec2 v_opposite_pixel[];

out vec3 c_position[];
out vec3 c_normal[];
out vec2 c_uv[];
out vec4 c_color[];
patch out uint c_edges;

// Image thickness (pixels) of the triangle with corners p, q, o: twice its area over its
// longest side.
float thickness(vec2 p, vec2 q, vec2 o) {
    precise vec2 e0 = q - p;
    precise vec2 e1 = o - p;
    precise float area2 = abs(e0.x * e1.y - e0.y * e1.x);
    precise float longest = max(max(length(e0), length(e1)), length(o - q));
    precise float t = area2 / max(longest, 1e-6);
    return t;
}

// Pieces for edge (v_i, v_j): .x exact (the edge's bend across its chord within
// `tolerance`), .y for attributes only (bend and uneven spacing within
// u_tess_along_px); .z the bend itself (pixels).
vec3 edge_levels(int i, int j, float tolerance) {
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
    float loose = max(sqrt(max(across, along) / u_tess_along_px), angle / u_tess_step);
    float exact = max(sqrt(across / tolerance), loose);
    return vec3(clamp(ceil(vec2(exact, loose)), 1.0, 64.0), across);
}

// Which way a face with edge (p, q), in its winding order, and third corner o faces the
// camera (origin): > 0 away. Evaluated by both faces of an edge with the same operands.
float facing(vec3 p, vec3 q, vec3 o) {
    precise float f = dot(cross(q - p, o - p), p);
    return f;
}

// Tolerance (px) for the bend of edge (v_i, v_j) across its chord. Where the edge may bound
// the object's image (a silhouette or occluding contour: the faces on its two sides face the
// camera differently or nearly edge-on; a mesh boundary) it is u_tess_tolerance_px. Inside the
// visible surface its image only carries attributes, but its pieces must stay inside both
// neighbouring faces' images so that no piece reaches past a silhouette edge of theirs: the
// tolerance is u_tess_inner_ratio times the thinner face's image thickness (from its corner
// pixels), within u_tess_tolerance_px .. u_tess_along_px. Both faces of the edge evaluate the
// same expressions on the same values, so they agree and cut it identically.
float edge_tolerance(int i, int j, int k) {
    if (v_opposite[i].w < 0.5) {
        return u_tess_tolerance_px;
    }
    vec3 a = v_position[i];
    vec3 b = v_position[j];
    vec3 o_self = v_position[k];
    vec3 o_nb = v_opposite[i].xyz;
    precise float f_self = facing(a, b, o_self);
    precise float f_nb = facing(b, a, o_nb);
    precise float n_self = length(cross(b - a, o_self - a)) * length(a);
    precise float n_nb = length(cross(a - b, o_nb - b)) * length(b);
    if (!(f_self * f_nb > 0.0 && abs(f_self) > u_tess_grazing * n_self && abs(f_nb) > u_tess_grazing * n_nb)) {
        return u_tess_tolerance_px;
    }
    precise float thin = min(thickness(v_pixel[i], v_pixel[j], v_pixel[k]),
                             thickness(v_pixel[j], v_pixel[i], v_opposite_pixel[i]));
    return clamp(u_tess_inner_ratio * thin, u_tess_tolerance_px, u_tess_along_px);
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
            float t0 = edge_tolerance(1, 2, 0);
            float t1 = edge_tolerance(2, 0, 1);
            float t2 = edge_tolerance(0, 1, 2);
            vec3 l0 = edge_levels(1, 2, t0);
            vec3 l1 = edge_levels(2, 0, t1);
            vec3 l2 = edge_levels(0, 1, t2);
            gl_TessLevelOuter[0] = l0.x;
            gl_TessLevelOuter[1] = l1.x;
            gl_TessLevelOuter[2] = l2.x;
            // Inner level: the interior rings' chords (bending by about bend / m^2, bend: the
            // patch's largest edge bend) are held to the patch's smallest edge tolerance, so
            // they stray from their images no more than its edges do; at least the attribute
            // level. An uncut triangle stays one triangle.
            float lx = max(l0.x, max(l1.x, l2.x));
            float ly = max(l0.y, max(l1.y, l2.y));
            float bend = max(l0.z, max(l1.z, l2.z));
            float m = clamp(ceil(sqrt(bend / min(t0, min(t1, t2)))), ly, 64.0);
            gl_TessLevelInner[0] = lx <= 1.0 && m <= 1.0 ? 1.0 : max(2.0, m);
        }
    }
}
