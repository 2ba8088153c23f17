#version 410 core
// Second composite step, run inside each object's rectangle only (scissor): scene colour over
// the background where an object is (elsewhere the first step's background stays), and the
// silhouette outline of objects drawn in outline mode (negative ids: pixels of the object with
// another id within OUTLINE_PX). Compiled in variants like
// background.frag.glsl: HAS_BACKGROUND, FLIP, SWAP_RB, and OUTLINE_PX (1 or 2).
uniform sampler2D u_background;
uniform sampler2D u_color;
uniform isampler2D u_ids;
uniform vec2 u_origin;       // viewport origin in window pixels
uniform ivec2 u_size;        // scene size in pixels

out vec4 frag;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy - u_origin);
#ifdef FLIP
    px.y = u_size.y - 1 - px.y;
#endif
    int id = texelFetch(u_ids, px, 0).r;
    if (id == 0) {
        discard;  // no object here: the background pass has drawn this pixel
    }
#ifdef HAS_BACKGROUND
    vec3 bg = texture(u_background, (vec2(px) + 0.5) / vec2(u_size)).rgb;
#else
    vec3 bg = vec3(0.0);
#endif
    vec4 c = texelFetch(u_color, px, 0);
    float a = c.a;
    if (id < 0) {
        // an edge pixel: a neighbour within OUTLINE_PX has another id, or lies outside the
        // image (the pixel is that close to the border; then no neighbour need be read)
        bool edge = any(lessThan(px, ivec2(OUTLINE_PX))) || any(greaterThanEqual(px, u_size - OUTLINE_PX));
        for (int dy = -OUTLINE_PX; dy <= OUTLINE_PX && !edge; ++dy) {
            for (int dx = -OUTLINE_PX; dx <= OUTLINE_PX; ++dx) {
                edge = edge || texelFetch(u_ids, px + ivec2(dx, dy), 0).r != id;
            }
        }
        a = edge ? c.a : 0.0;
    }
    vec3 rgb = mix(bg, c.rgb, a);
#ifdef SWAP_RB
    rgb = rgb.bgr;
#endif
    frag = vec4(rgb, 1.0);
}
