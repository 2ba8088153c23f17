#version 410 core
// Projects camera-frame points with camera.glsl and returns them by transform feedback:
// out_uv_valid = (u, v, 1 if inside the field of view else 0). Used by the tests that hold
// the GPU projection to vispose.camera.
#include "camera.glsl"

in vec3 in_point;
out vec3 out_uv_valid;

void main() {
    float valid = (cam_angle(in_point) <= u_cam_max_angle && length(in_point) > 0.0) ? 1.0 : 0.0;
    out_uv_valid = vec3(cam_project(in_point), valid);
    gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
}
