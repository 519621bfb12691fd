/* Shared declarations of the PRT shader (GPUShaderCreateInfo.typedef_source).
 * PRT_NLIGHT: vec4 entries of the method's lighting block (set per variant).
 * std140: every member is a vec4; the Python side packs the same order. */
struct PRTLighting {
  mat4 view_projection;     /* world to clip space */
  vec4 params;              /* x: 2^exposure, y: texture width in texels, z, w: read-back framebuffer size */
  vec4 eye;                 /* xyz: the eye (w = 1) or the direction towards the viewer (w = 0), world */
  vec4 coeffs[PRT_NLIGHT];  /* the method's lighting rows (e.g. rotated SH coefficients in rgb) */
};
