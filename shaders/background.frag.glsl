#version 410 core
// First composite step: the background image (or black) over the whole viewport.
// Compiled in variants (software rasterizers run uniform branches per pixel): HAS_BACKGROUND,
// FLIP (image row 0 at the top of the window), SWAP_RB (write RGB, as windows show).
uniform sampler2D u_background;
uniform vec2 u_origin;       // viewport origin in window pixels
uniform vec2 u_size;         // viewport size in pixels

out vec4 frag;

void main() {
#ifdef HAS_BACKGROUND
    vec2 q = (gl_FragCoord.xy - u_origin) / u_size;
#ifdef FLIP
    q.y = 1.0 - q.y;
#endif
    vec3 bg = texture(u_background, q).rgb;
#else
    vec3 bg = vec3(0.0);
#endif
#ifdef SWAP_RB
    bg = bg.bgr;
#endif
    frag = vec4(bg, 1.0);
}
