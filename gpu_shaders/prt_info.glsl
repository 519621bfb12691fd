/* Shared declarations of the PRT shader (GPUShaderCreateInfo.typedef_source).
 * Defines (set per variant): PRT_NCOEFF (lmax+1)^2, PRT_GROUPS = ceil(PRT_NCOEFF / 4) texels per
 * channel, PRT_CHANNELS 1 (scalar transfer) or 3 (per colour channel).
 * std140: every member is a vec4; the Python side packs the same order. */
struct PRTLighting {
  mat4 view_projection;     /* world to clip space */
  vec4 params;              /* x: 2^exposure, y: texture width in texels, z, w: read-back framebuffer size */
  vec4 coeffs[PRT_NCOEFF];  /* rgb: rotated lighting coefficient k (linear radiance) */
};
