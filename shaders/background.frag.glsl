#version 410 core
// First composite step: the background image over the whole viewport (background.vert.glsl;
// without a background the renderer clears to black instead). SWAP_RB writes RGB, as windows
// show, from the BGR texture.
uniform sampler2D u_background;

in vec2 v_uv;
out vec4 frag;

void main() {
    vec3 bg = texture(u_background, v_uv).rgb;
#ifdef SWAP_RB
    bg = bg.bgr;
#endif
    frag = vec4(bg, 1.0);
}
