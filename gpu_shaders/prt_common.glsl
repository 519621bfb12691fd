/* Helpers for the methods' GLSL files: PRT_TEXEL(tex, index) is texel `index` of a per-vertex
 * data texture, whose rows are light.params.y texels wide, PRT_LAYER_ROWS rows to a layer of a
 * 2D array and PRT_PART_ROWS rows to a texture (a part: the samplers tex_p0, tex_p1, ...;
 * gpu_shaders/prt_draw.py wraps the engine's texel arrays so). PRT_TEXEL_AT(tex, x, row) is
 * texel x of a row counted across layers and parts, through the function `vec4 tex(int x, int
 * row)` that gpu_shaders/shaders.py generates per sampler. */
#define PRT_TEXEL_AT(tex, x, row) tex((x), (row))
#define PRT_TEXEL(tex, index) PRT_TEXEL_AT(tex, (index) % int(light.params.y), (index) / int(light.params.y))
