/* Helpers for the methods' GLSL files: PRT_TEXEL(tex, index) is texel `index` of a per-vertex
 * data texture whose rows are light.params.y texels wide (gpu_shaders/prt_draw.py wraps the
 * engine's texel arrays into such rows). */
#define PRT_TEXEL(tex, index) texelFetch(tex, ivec2((index) % int(light.params.y), (index) / int(light.params.y)), 0)
