#version 410 core
// Per mesh vertex: into the camera frame and through the camera model once; the tessellation
// stages subdivide (mesh.tesc.glsl) and project the generated vertices (mesh.tese.glsl).
#include "camera.glsl"

uniform mat4 u_cam_T_obj;
uniform mat3 u_cam_R_obj;  // normal matrix (inverse transpose of the rotation part)

in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in vec4 in_color;
in float in_edges;
in vec4 in_opposite;  // neighbour's corner across edge (this vertex, next vertex); w: it exists

// precise: computed without fused or reordered arithmetic, so that a corner's values here and
// as a neighbour's opposite corner (v_opposite) are the same bits
precise out vec3 v_position;  // camera frame, metres
precise out vec2 v_pixel;     // cam_project_raster of v_position
out float v_angle;    // off-axis angle (radians)
out vec3 v_normal;    // camera frame
out vec2 v_uv;
out vec4 v_color;
out float v_edges;
precise out vec4 v_opposite;      // that corner in the camera frame, w as given
precise out vec2 v_opposite_pixel;

void main() {
    v_position = (u_cam_T_obj * vec4(in_position, 1.0)).xyz;
    v_pixel = cam_project_raster(v_position, v_angle);
    v_normal = u_cam_R_obj * in_normal;
    v_uv = in_uv;
    v_color = in_color;
    v_edges = in_edges;
    // transformed and projected exactly as the neighbour's own vertex shader does it
    v_opposite = vec4((u_cam_T_obj * vec4(in_opposite.xyz, 1.0)).xyz, in_opposite.w);
    float unused;
    v_opposite_pixel = cam_project_raster(v_opposite.xyz, unused);
}
