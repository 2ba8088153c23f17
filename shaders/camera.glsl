// camera.glsl: the one GLSL copy of the projections of vispose/camera.py and
// vispose/camera_unified.py.
// Included by every shader that projects points (an include line naming this file).
//
// Conventions as in vispose.camera: OpenCV camera frame (x right, y down, z forward), pixel
// centres at integer coordinates. The model is chosen at compile time (CAM_MODEL, defined by
// vispose/render/gl_camera.py: shaders are specialized, software rasterizers run uniform
// branches per vertex and pixel):
//   0  Kannala-Brandt / equidistant (paper Eq. 1 with distortion):
//        theta = atan2(r, z), theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
//        u = fx theta_d x / r + cx,  v = fy theta_d y / r + cy,  r = sqrt(x^2 + y^2)
//   1  Pinhole with radial-tangential distortion (k1, k2, p1, p2, k3) on xn = x / z, yn = y / z.
//   2  Double Sphere (xi, alpha) = u_cam_k.xy (vispose/camera_unified.py):
//        d1 = |p|, d2 = sqrt(x^2 + y^2 + (xi d1 + z)^2), u = fx x / (alpha d2 + (1 - alpha)(xi d1 + z)) + cx
//   3  EUCM (alpha, beta) = u_cam_k.xy:
//        d = sqrt(beta (x^2 + y^2) + z^2), u = fx x / (alpha d + (1 - alpha) z) + cx
// The Python side sets these uniforms from the camera object (vispose/render/gl_camera.py).

#ifndef CAM_MODEL
#error CAM_MODEL (0 kannala_brandt, 1 pinhole, 2 double_sphere, 3 eucm) must be defined
#endif
uniform vec4 u_cam_fc;          // fx, fy, cx, cy
uniform vec4 u_cam_k;           // KB: k1..k4; radtan: k1, k2, p1, p2; DS: xi, alpha; EUCM: alpha, beta
uniform float u_cam_k5;         // radtan: k3
uniform float u_cam_max_angle;  // radians off axis the camera images
uniform float u_cam_clamp_angle;    // where far out-of-view points are pinned (see cam_project_raster)
uniform float u_cam_rim;            // models 0, 2, 3: normalized radius of the field-of-view edge
uniform float u_cam_rim_slope;      // its derivative by the angle at max_angle (at least 0.3)
uniform float u_cam_discard_angle;  // fragments of geometry beyond this angle are never drawn

// Angle (radians) between a camera-frame point and the optical axis.
float cam_angle(vec3 p) {
    return atan(length(p.xy), p.z);
}

// Kannala-Brandt: theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8).
float cam_kb_theta_d(float theta) {
    float t2 = theta * theta;
    return theta * (1.0 + t2 * (u_cam_k.x + t2 * (u_cam_k.y + t2 * (u_cam_k.z + t2 * u_cam_k.w))));
}

// Pinhole: pixel of normalized coordinates n = (x / z, y / z) through radtan (k1, k2, p1, p2, k3).
vec2 cam_pinhole_pixel(vec2 n) {
    float r2 = dot(n, n);
    float radial = 1.0 + r2 * (u_cam_k.x + r2 * (u_cam_k.y + r2 * u_cam_k5));
    float p1 = u_cam_k.z;
    float p2 = u_cam_k.w;
    vec2 d = vec2(n.x * radial + 2.0 * p1 * n.x * n.y + p2 * (r2 + 2.0 * n.x * n.x),
                  n.y * radial + p1 * (r2 + 2.0 * n.y * n.y) + 2.0 * p2 * n.x * n.y);
    return u_cam_fc.xy * d + u_cam_fc.zw;
}

// Double Sphere / EUCM denominators: the pixel is fc.xy * p.xy / den + fc.zw.
float cam_ds_den(vec3 p) {
    float zs = u_cam_k.x * length(p) + p.z;
    return u_cam_k.y * sqrt(dot(p.xy, p.xy) + zs * zs) + (1.0 - u_cam_k.y) * zs;
}

float cam_eucm_den(vec3 p) {
    return u_cam_k.x * sqrt(u_cam_k.y * dot(p.xy, p.xy) + p.z * p.z) + (1.0 - u_cam_k.x) * p.z;
}

// Pixel (u, v) of a camera-frame point (the camera's project).
vec2 cam_project(vec3 p) {
#if CAM_MODEL == 0
    float r = length(p.xy);
    float theta = atan(r, p.z);
    vec2 m = r > 0.0 ? p.xy * (cam_kb_theta_d(theta) / r) : vec2(0.0);
    return u_cam_fc.xy * m + u_cam_fc.zw;
#elif CAM_MODEL == 2
    return u_cam_fc.xy * p.xy / cam_ds_den(p) + u_cam_fc.zw;
#elif CAM_MODEL == 3
    return u_cam_fc.xy * p.xy / cam_eucm_den(p) + u_cam_fc.zw;
#else
    return cam_pinhole_pixel(p.xy / p.z);
#endif
}

// Pixel of p for rasterization, and p's angle off axis (`theta`, unclamped). Inside the
// field of view this is cam_project. Beyond it the angle is first limited to
// u_cam_clamp_angle (radially symmetric models: just short of the backward axis, where the
// image direction is undefined; pinhole: just below 90 degrees), and for the radially
// symmetric models the radius continues linearly from the rim: the model may flatten, fold
// back or end there, while this keeps out-of-view geometry outside the rim with even
// spacing, so subdivided edges stay close to their images. Only fragments inside the field
// of view are kept (cam_fragment_in_view).
vec2 cam_project_raster(vec3 p, out float theta) {
    float r = length(p.xy);
    theta = atan(r, p.z);
    float tc = min(theta, u_cam_clamp_angle);
    vec2 dir = r > 0.0 ? p.xy / r : vec2(0.0);
#if CAM_MODEL == 1
    return cam_pinhole_pixel(dir * tan(tc));
#else
    if (tc > u_cam_max_angle) {
        return u_cam_fc.xy * (dir * (u_cam_rim + u_cam_rim_slope * (tc - u_cam_max_angle))) + u_cam_fc.zw;
    }
#if CAM_MODEL == 0
    return u_cam_fc.xy * (dir * cam_kb_theta_d(tc)) + u_cam_fc.zw;
#else
    return cam_project(p);
#endif
#endif
}

// Whether a fragment at pixel uv, whose geometry lies at (interpolated) angle `angle` off
// axis, belongs to the image. Kannala-Brandt: the pixel's own ray is inside the field of view
// (|normalized pixel| <= theta_d(max_angle), exact), and the geometry is not far behind the
// rim (no wrap-around); the same for Double Sphere and EUCM. Pinhole: the interpolated
// angle is within max_angle.
bool cam_fragment_in_view(vec2 uv, float angle) {
    if (angle > u_cam_discard_angle) {
        return false;
    }
#if CAM_MODEL != 1
    vec2 m = (uv - u_cam_fc.zw) / u_cam_fc.xy;
    return dot(m, m) <= u_cam_rim * u_cam_rim;
#else
    return true;
#endif
}

// Window position (normalized device coordinates) of pixel uv in an image of size_px;
// flip_y = -1 puts image row 0 at the top of a window, +1 at framebuffer row 0.
vec2 cam_pixel_to_ndc(vec2 uv, vec2 size_px, float flip_y) {
    vec2 ndc = (uv + 0.5) / size_px * 2.0 - 1.0;
    return vec2(ndc.x, ndc.y * flip_y);
}

// Undistorted pinhole (CAM_MODEL 1 with zero distortion, drawn without subdivision by
// mesh_linear.vert.glsl): the clip-space position of camera-frame point p. Its perspective
// division gives cam_pixel_to_ndc(uv, size_px, 1.0) of its pixel uv = fc.xy * p.xy / p.z +
// fc.zw, its w is the depth p.z, so the rasterizer interpolates attributes perspective-
// correctly and clips at z = near and z = far (the depth test uses the fragment's own depth).
vec4 cam_linear_clip(vec3 p, vec2 size_px, float near, float far) {
    vec2 s = 2.0 / size_px;
    vec2 xy = s * (u_cam_fc.xy * p.xy + (u_cam_fc.zw + 0.5) * p.z) - p.z;
    float z = ((far + near) * p.z - 2.0 * far * near) / (far - near);
    return vec4(xy, z, p.z);
}
