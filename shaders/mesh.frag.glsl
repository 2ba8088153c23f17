#version 410 core
// Scene pass. Always writes the object id, the distance along the ray (metres) and a
// depth for the inter-object occlusion test; with COLOR_PASS also the shaded colour, and
// the id negated for objects drawn in outline mode (the composite pass draws their
// silhouette; the renderer returns absolute ids).
#include "camera.glsl"

// The subdivided path (mesh.tese.glsl) interpolates linearly in the image, between vertices
// close enough for that; the linear path (mesh_linear.vert.glsl, LINEAR_CAMERA) perspective-
// correctly, and takes the angle off axis from the exact camera-frame point.
#ifdef LINEAR_CAMERA
#define VARYING smooth
#else
#define VARYING noperspective
noperspective in float t_angle;
#endif
VARYING in vec3 t_pos_cam;
VARYING in vec3 t_normal;
VARYING in vec2 t_uv;
VARYING in vec4 t_color;
VARYING in vec3 t_bary;
flat in uint t_edges;

uniform int u_object_id;
uniform float u_near;
uniform float u_log_depth_scale;  // 1 / log(far / near)

layout(location = 0) out int out_id;
layout(location = 1) out float out_distance;

#ifdef COLOR_PASS
layout(location = 2) out vec4 out_color;

uniform sampler2D u_texture;
uniform int u_color_source;   // 0 flat colour, 1 texture, 2 vertex colours
uniform vec3 u_color;         // b, g, r
uniform float u_alpha;
uniform int u_mode;           // 0 solid / textured, 1 wireframe, 2 outline
uniform bool u_lighting;
uniform float u_wire_width;   // pixels
#endif

void main() {
    float d = length(t_pos_cam);
#ifdef LINEAR_CAMERA
    float t_angle = cam_angle(t_pos_cam);
#endif
    if (!cam_fragment_in_view(gl_FragCoord.xy - 0.5, t_angle) || d < u_near) {
        discard;
    }
    out_id = u_object_id;
    out_distance = d;
    gl_FragDepth = clamp(log(d / u_near) * u_log_depth_scale, 0.0, 1.0);
#ifdef COLOR_PASS
    vec3 base = u_color;
    if (u_color_source == 1) {
        base = texture(u_texture, vec2(t_uv.x, 1.0 - t_uv.y)).rgb;
    } else if (u_color_source == 2) {
        base = t_color.rgb;
    }
    float shade = 1.0;
    if (u_lighting) {
        vec3 n = normalize(t_normal);
        vec3 view = -t_pos_cam / max(d, 1e-12);
        shade = 0.35 + 0.65 * abs(dot(n, view));
    }
    float alpha = u_alpha;
    if (u_mode == 1) {
        // distance (px) to each edge of the mesh triangle; edge 0 (v0-v1) is where the
        // weight of v2 vanishes, edge 1 (v1-v2) that of v0, edge 2 (v2-v0) that of v1
        vec3 w = fwidth(t_bary);
        vec3 e = t_bary / max(w, vec3(1e-12));
        float big = 1e9;
        float d0 = (t_edges & 1u) != 0u ? e.z : big;
        float d1 = (t_edges & 2u) != 0u ? e.x : big;
        float d2 = (t_edges & 4u) != 0u ? e.y : big;
        if (min(d0, min(d1, d2)) > u_wire_width) {
            alpha = 0.0;
        }
    } else if (u_mode == 2) {
        out_id = -u_object_id;
        shade = 1.0;
        base = u_color;
    }
    out_color = vec4(base * shade, alpha);
#endif
}
