/* Diffuse SH transfer vectors (prt_addon.methods.SHVectorMethod; unshadowed, shadowed and
 * interreflected transfer): radiance = albedo / pi * (transfer . lighting).
 * transfer_tex: texel (vertex * PRT_CHANNELS + channel) * PRT_GROUPS + group holds 4
 * coefficients (prt_addon/codecs/sh_vector.py); light.coeffs[k].rgb: rotated lighting
 * coefficient k. Defines: PRT_NCOEFF (lmax+1)^2, PRT_GROUPS ceil(PRT_NCOEFF / 4), PRT_CHANNELS
 * 1 (scalar transfer) or 3 (per colour channel). Diffuse: position, normal and view are baked
 * into the transfer or unused. */
vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
{
  vec3 irradiance = vec3(0.0);
  for (int c = 0; c < PRT_CHANNELS; c++) {
    int base = (vertex * PRT_CHANNELS + c) * PRT_GROUPS;
    for (int g = 0; g < PRT_GROUPS; g++) {
      vec4 t = PRT_TEXEL(transfer_tex, base + g);
      for (int j = 0; j < 4; j++) {
        int k = 4 * g + j;
        if (k < PRT_NCOEFF) {
          if (PRT_CHANNELS == 1) {
            irradiance += t[j] * light.coeffs[k].rgb;
          }
          else {
            irradiance[c] += t[j] * light.coeffs[k][c];
          }
        }
      }
    }
  }
  return albedo * irradiance / 3.14159265358979;
}
