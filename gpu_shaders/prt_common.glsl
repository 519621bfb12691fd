/* Helpers for the methods' GLSL files: PRT_TEXEL(tex, index) is texel `index` of a per-vertex
 * data texture, a 2D array whose rows are light.params.y texels wide and whose layers hold
 * PRT_LAYER_ROWS rows each (gpu_shaders/prt_draw.py wraps the engine's texel arrays so).
 * PRT_TEXEL_AT(tex, x, row) is texel x of a row counted across layers. */
#define PRT_TEXEL_AT(tex, x, row) texelFetch(tex, ivec3((x), (row) % PRT_LAYER_ROWS, (row) / PRT_LAYER_ROWS), 0)
#define PRT_TEXEL(tex, index) PRT_TEXEL_AT(tex, (index) % int(light.params.y), (index) / int(light.params.y))
