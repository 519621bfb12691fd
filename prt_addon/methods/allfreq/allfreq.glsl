/* All-frequency transfer (prt_addon/methods/allfreq/): visibility bits on the cube grid,
 * relit by bright point lights through bilinearly filtered bits plus the residual lighting in SH
 * (SPLIT), or by the Haar-approximated map through every bit (HAAR, AF_HAAR defined).
 *
 * bits_tex: per vertex AF_BIT_TEXELS texels of four floats, each an exact 24-bit integer: bit t
 *   of the grid is bit (t % 24) of float (t / 24). sh_tex: per vertex and channel AF_SH_GROUPS
 *   texels: AF_NRES residual coefficients then AF_NBOUNCE bounce coefficients
 *   (cube_bits.py beside this file). light.coeffs: [0].x the light count, then per light 4 rows (direction
 *   (w: 1 + its light-bounce table height, 0 none), energy (w = 1: drawn per pixel), the 4 filter taps' texel indices, their weights), then AF_NRES residual lighting
 *   rows and AF_NBOUNCE rows of the lights' SH (SPLIT); [0].x the texel count of haar_tex, then
 *   AF_NBOUNCE rows of the whole map's SH (HAAR). */
float af_bit(int vertex, int index)
{
  int chunk = index / 24;
  vec4 t = PRT_TEXEL(bits_tex, vertex * AF_BIT_TEXELS + chunk / 4);
  uint word = uint(t[chunk % 4]);
  return float((word >> uint(index % 24)) & 1u);
}

vec3 af_sh(int vertex, int first, int count, int row)
{
  /* sum over `count` coefficients from `first` of the vertex's SH part with lighting rows from
   * `row`, fetching each texel (4 coefficients) once */
  vec3 sum = vec3(0.0);
  for (int c = 0; c < AF_CHANNELS; c++) {
    int base = (vertex * AF_CHANNELS + c) * AF_SH_GROUPS;
    for (int g = first / 4; g <= (first + count - 1) / 4; g++) {
      vec4 t = PRT_TEXEL(sh_tex, base + g);
      for (int j = 0; j < 4; j++) {
        int k = 4 * g + j - first;
        if (k >= 0 && k < count) {
          if (AF_CHANNELS == 1) {
            sum += t[j] * light.coeffs[row + k].rgb;
          }
          else {
            sum[c] += t[j] * light.coeffs[row + k][c];
          }
        }
      }
    }
  }
  return sum;
}

#if AF_LB_H > 0
vec3 af_light_bounce(int vertex, int slot, vec3 d)
{
  /* lb_tex: per vertex, channel and table height AF_LB_N values (AF_LB_N / 4 texels), the
   * bright lights' first bounce missed by the SH bounce at AF_LB_N azimuths (light_bounce.py
   * beside this file); linear between azimuths */
  float u = (abs(d.x) + abs(d.y) > 0.0) ? atan(d.y, d.x) * (float(AF_LB_N) / 6.28318530718) : 0.0;
  u -= floor(u / float(AF_LB_N)) * float(AF_LB_N);
  float cell = floor(u);
  float t = u - cell;
  int j0 = int(cell) % AF_LB_N;
  int j1 = (j0 + 1) % AF_LB_N;
  vec3 out_value = vec3(0.0);
  for (int c = 0; c < AF_CHANNELS; c++) {
    int base = ((vertex * AF_CHANNELS + c) * AF_LB_H + slot) * (AF_LB_N / 4); /* in texels */
    float a = PRT_TEXEL(lb_tex, base + j0 / 4)[j0 % 4];
    float b = PRT_TEXEL(lb_tex, base + j1 / 4)[j1 % 4];
    float value = mix(a, b, t);
    if (AF_CHANNELS == 1) {
      out_value = vec3(value);
    }
    else {
      out_value[c] = value;
    }
  }
  return out_value;
}
#endif

#ifdef AF_HAAR
vec3 af_texel_direction(int t)
{
  int face = t / (AF_SIZE * AF_SIZE);
  int rest = t - face * AF_SIZE * AF_SIZE;
  float v = -1.0 + 2.0 * (float(rest / AF_SIZE) + 0.5) / float(AF_SIZE);
  float u = -1.0 + 2.0 * (float(rest % AF_SIZE) + 0.5) / float(AF_SIZE);
  float s = (face % 2 == 0) ? 1.0 : -1.0;
  int axis = face / 2;
  vec3 d = (axis == 0) ? vec3(s, u, v) : ((axis == 1) ? vec3(u, s, v) : vec3(u, v, s));
  return normalize(d);
}
#endif

vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
{
  vec3 light_sum = vec3(0.0);
#ifdef AF_HAAR
  /* haar_tex texel t: rgb the approximated radiance times the texel's solid angle */
  for (int k = 0; k < AF_BIT_TEXELS * 4; k++) {
    uint word = uint(PRT_TEXEL(bits_tex, vertex * AF_BIT_TEXELS + k / 4)[k % 4]);
    while (word != 0u) {
      int bit = findLSB(word);
      word &= word - 1u;
      int t = k * 24 + bit;
      vec3 d = af_texel_direction(t);
      light_sum += max(dot(normal, d), 0.0) * PRT_TEXEL(haar_tex, t).rgb;
    }
  }
  int row = 1;
#else
  int count = int(light.coeffs[0].x);
  for (int m = 0; m < count; m++) {
    vec4 dir = light.coeffs[1 + 4 * m];
    vec4 energy = light.coeffs[2 + 4 * m];
    vec4 taps = light.coeffs[3 + 4 * m];
    vec4 weights = light.coeffs[4 + 4 * m];
#  if AF_LB_H > 0
    if (dir.w > 0.5) { /* its first bounce, exact, beside the SH bounce (per-pixel lights too) */
      light_sum += af_light_bounce(vertex, int(dir.w + 0.5) - 1, dir.xyz) * energy.rgb;
    }
#  endif
#  ifdef PRT_PIXEL_LIGHTS
    if (energy.w > 0.5) {
      continue; /* its direct light is drawn per pixel, through its shadow map (prt_shadow.glsl) */
    }
#  endif
    float seen = weights.x * af_bit(vertex, int(taps.x)) + weights.y * af_bit(vertex, int(taps.y)) +
                 weights.z * af_bit(vertex, int(taps.z)) + weights.w * af_bit(vertex, int(taps.w));
    light_sum += seen * max(dot(normal, dir.xyz), 0.0) * energy.rgb;
  }
  int row = 1 + 4 * AF_MAX_LIGHTS;
  light_sum += af_sh(vertex, 0, AF_NRES, row);
  row += AF_NRES;
#endif
  if (AF_NBOUNCE > 0) {
    light_sum += af_sh(vertex, AF_NRES, AF_NBOUNCE, row);
  }
  return albedo * light_sum / 3.14159265358979;
}
