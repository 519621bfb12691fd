/* Shared declarations of the clay shader (passed to GPUShaderCreateInfo.typedef_source).
 * std140 layout: keep members vec4-aligned; the Python side packs the same order. */
struct PRTViewParams {
  mat4 view_projection; /* world to clip space */
  vec4 light_direction; /* xyz: unit vector towards the key light (world space) */
  vec4 light_color;     /* rgb: key light radiance scale; a: ambient fraction */
  vec4 exposure;        /* x: 2^exposure multiplier applied to the final colour */
};
