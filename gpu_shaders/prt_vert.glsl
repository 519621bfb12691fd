/* PRT shader, vertex stage: outgoing radiance = albedo / pi * (transfer . lighting), per vertex.
 * Transfer lives in a float texture: texel (vertex * PRT_CHANNELS + channel) * PRT_GROUPS + group
 * holds 4 coefficients, wrapped into rows of params.y texels. Output: linear scene radiance times
 * the exposure multiplier, clamped at 0 (SH ringing can dip below). */
vec4 transfer_texel(int index)
{
  int width = int(light.params.y);
  return texelFetch(transfer_tex, ivec2(index % width, index / width), 0);
}

void main()
{
  vec3 irradiance = vec3(0.0);
  for (int c = 0; c < PRT_CHANNELS; c++) {
    int base = (vidx * PRT_CHANNELS + c) * PRT_GROUPS;
    for (int g = 0; g < PRT_GROUPS; g++) {
      vec4 t = transfer_texel(base + g);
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
  v_color = max(albedo * irradiance / 3.14159265358979 * light.params.x, vec3(0.0));
#ifdef PRT_READBACK
  /* one pixel per vertex, row-major in a framebuffer params.z pixels wide (tests, read-back) */
  int w = int(light.params.z);
  vec2 pixel = vec2(float(vidx % w) + 0.5, float(vidx / w) + 0.5);
  gl_Position = vec4(pixel / vec2(float(w), light.params.w) * 2.0 - 1.0, 0.0, 1.0);
  gl_PointSize = 1.0;
#else
  gl_Position = light.view_projection * (model * vec4(pos, 1.0));
  /* A tiny depth bias towards the viewer: the same surface drawn by Blender underneath loses the
   * depth test to ours instead of z-fighting, while other objects still occlude it. */
  gl_Position.z -= 2e-5 * gl_Position.w;
#endif
}
