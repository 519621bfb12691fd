/* Irradiance from diffuse SH transfer vectors (prt_addon/codecs/sh_vector.py): the transfer of
 * a vertex dotted with the lighting rows, per channel where the transfer is coloured.
 * transfer_tex: texel (vertex * PRT_CHANNELS + channel) * PRT_GROUPS + group holds 4
 * coefficients; light.coeffs[k].rgb: rotated lighting coefficient k. Defines: PRT_NCOEFF
 * (lmax+1)^2, PRT_GROUPS ceil(PRT_NCOEFF / 4), PRT_CHANNELS 1 (scalar transfer) or 3 (per
 * colour channel). Shared by the diffuse methods and the glossy method's diffuse part. */
vec3 prt_sh_irradiance(int vertex)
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
  return irradiance;
}
