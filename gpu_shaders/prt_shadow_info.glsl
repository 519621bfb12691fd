/* The per-pixel lights of a PRT shader variant that draws them (PRT_PIXEL_LIGHTS): each with
 * its shadow map (gpu_shaders/shadows.py; prt_addon/shadowmap.py for the frame). std140. */
struct PRTShadows {
  mat4 lookup[PRT_MAX_MAPS];    /* world to (s, t, depth): the map's coordinates */
  vec4 direction[PRT_MAX_MAPS]; /* xyz: towards the light (world); w: a texel's world size */
  vec4 energy[PRT_MAX_MAPS];    /* rgb: radiance x solid angle; w: depth units per world unit */
  vec4 shape[PRT_MAX_MAPS];     /* x: tan of the light's angular radius, yz: a texel's world size along s, t */
  vec4 params;                  /* x: the lights' count, y: the maps' side in texels */
};
/* The object's dielectric specular layer (prt_layer.glsl; brdf.layer_block). std140. */
struct PRTSurface {
  vec4 layer;     /* x: GGX alpha, y: the IOR of its Fresnel, z: F0, w: 1 - Metallic (0: none) */
  vec4 tint;      /* rgb: Specular Tint */
  vec4 ms;        /* rgb: the multiply scattered light's Fresnel colour F_ms */
  vec4 table[24]; /* per view cosine (brdf.MU_GRID): rgb E(mu), a (1 - E_ss) / E_ss */
};
