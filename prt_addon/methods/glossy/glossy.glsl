/* Glossy transfer (prt_addon/methods/glossy/): the diffuse SH vectors' irradiance
 * (the diffuse package's sh_irradiance.glsl, included before this file: transfer_tex and its PRT_NCOEFF,
 * PRT_GROUPS, PRT_CHANNELS defines) weighted by (1 - metallic)(1 - max_rgb dielectric albedo),
 * plus the specular lobe toward the eye in world SH per channel dotted with the transferred
 * radiance T L, which the CPU makes per cluster and rotation.
 *
 * vertex_tex: per vertex GS_VTEXELS texels: (cluster, material, 0, 0), then the CPCA weights.
 * material_tex: GS_MU_TEXELS texels holding the GS_NMU view cosines of the tables
 *   (brdf.py, MU_GRID) and GS_K texels of the lobe's local directions d_k
 *   (brdf.py, lobe_directions), then per material and cosine GS_MTEXELS texels:
 *   (specular albedo rgb, metallic), (dielectric albedo rgb, 1 where the World's reflection is the
 *   lookup alone, sharp.py), and per direction k and band l
 *   the zonal weight rgb at 2 + k (GS_LMAX + 1) + l (brdf.py, LobeTable); with GS_SHARP the
 *   first weight's w is the SH lobe's roughness (sharp.blocked_scale).
 * cluster_tex (per object, remade when the light turns): texel (cluster * (GS_NV + 1) + j) *
 *   GS_BLOCK + i holds coefficient i < GS_N of the cluster's mean (j = 0) or basis vector j
 *   applied to the rotated light, rgb (GS_BLOCK: GS_N rounded up to a power of two).
 * The lobe is evaluated in the real SH of prt_addon/sh.py (index l(l+1)+m, no Condon-Shortley
 * phase, Z up).
 * Lookups of the World (GS_SHARP, sharp.py): material_tex's last texel per material and cosine
 *   holds the albedo at the material's own roughness and that roughness (w; -1: none), the one
 *   before it how far the lookups turn from R toward the normal at that roughness (x) and at the
 *   SH lobe's (y) (principled.py, LobeTable.lookup_turn); sharp_tex
 *   per vertex GS_BIT_TEXELS texels of 24-bit integers, its visibility bits on the 6 x GS_GRID x
 *   GS_GRID cube grid (bit t: bit t % 24 of float t / 24); light.coeffs[GS_ROWS] x the level
 *   count, [GS_ROWS + 1 .. 3] the lookup rotation's rows, [GS_ROWS + 4 + k] level k's texel
 *   offset, width, height and roughness in prefiltered_tex (prt_addon/prefilter.py). */
#define GS_PI 3.14159265358979

float gs_mu_grid(int k)
{
  return PRT_TEXEL(material_tex, k / 4)[k % 4];
}

vec4 gs_material(int material, int k, int t)
{
  return PRT_TEXEL(material_tex, GS_MU_TEXELS + GS_K + (material * GS_NMU + k) * GS_MTEXELS + t);
}

/* y[l(l+1)+m] of band l, order m >= 0, from Q = P_l^m / sin^m and Re/Im (x + iy)^m (a macro: a
 * function taking the array inout would copy it in and out at every call) */
#define GS_STORE(y, l, m, q, cm, sm) \
  if ((m) == 0) { \
    y[(l) * ((l) + 1)] = (q); \
  } \
  else { \
    y[(l) * ((l) + 1) + (m)] = 1.41421356237310 * (q) * (cm); \
    y[(l) * ((l) + 1) - (m)] = 1.41421356237310 * (q) * (sm); \
  }

/* Real orthonormal SH at the unit direction d: normalized associated Legendre functions over
 * sin(theta)^m by their recurrences, times Re/Im (x + iy)^m (as prt_addon.sh.evaluate_basis) */
void gs_sh(vec3 d, out float y[GS_N])
{
  float cm = 1.0;
  float sm = 0.0;
  float diag = 0.282094791773878;
  for (int m = 0; m <= GS_LMAX; m++) {
    if (m > 0) {
      float c2 = cm * d.x - sm * d.y;
      sm = cm * d.y + sm * d.x;
      cm = c2;
      diag *= sqrt(float(2 * m + 1) / float(2 * m));
    }
    GS_STORE(y, m, m, diag, cm, sm);
    float q2 = 0.0;
    float q1 = diag;
    if (m + 1 <= GS_LMAX) {
      q1 = sqrt(float(2 * m + 3)) * d.z * diag;
      q2 = diag;
      GS_STORE(y, m + 1, m, q1, cm, sm);
    }
    for (int l = m + 2; l <= GS_LMAX; l++) {
      float a = sqrt(float(4 * l * l - 1) / float(l * l - m * m));
      float b = sqrt(float((l - 1) * (l - 1) - m * m) / float(4 * (l - 1) * (l - 1) - 1));
      float q = a * (d.z * q1 - b * q2);
      GS_STORE(y, l, m, q, cm, sm);
      q2 = q1;
      q1 = q;
    }
  }
}

/* the material's tables at a view cosine: linear between the grid's cosines i0 and i0 + 1 by t
 * (the cell from the grid's sine spacing, then checked against its ends) */
void gs_mu_cell(float mu, out int i0, out float t)
{
  float muc = clamp(mu, gs_mu_grid(0), 1.0);
  float spacing = 0.98 / float(GS_NMU - 1);
  i0 = clamp(int(floor((asin(muc) / (0.5 * GS_PI) - 0.02) / spacing)), 0, GS_NMU - 2);
  if (i0 > 0 && muc < gs_mu_grid(i0)) {
    i0 -= 1;
  }
  else if (i0 < GS_NMU - 2 && muc >= gs_mu_grid(i0 + 1)) {
    i0 += 1;
  }
  float m0 = gs_mu_grid(i0);
  t = (muc - m0) / (gs_mu_grid(i0 + 1) - m0);
}

#ifdef GS_SHARP
float gs_bit(int vertex, int index)
{
  int chunk = index / 24;
  vec4 t = PRT_TEXEL(sharp_tex, vertex * GS_BIT_TEXELS + chunk / 4);
  uint word = uint(t[chunk % 4]);
  return float((word >> uint(index % 24)) & 1u);
}

/* the vertex's bits at direction d, bilinear between the texel centres about it on its face */
float gs_visible(int vertex, vec3 d)
{
  vec3 a = abs(d);
  int axis = (a.x >= a.y && a.x >= a.z) ? 0 : (a.y >= a.z ? 1 : 2);
  float major = d[axis];
  int face = 2 * axis + (major < 0.0 ? 1 : 0);
  float u = d[axis == 0 ? 1 : 0] / abs(major);
  float v = d[axis == 2 ? 1 : 2] / abs(major);
  float n = float(GS_GRID);
  float gx = clamp((u + 1.0) * 0.5 * n - 0.5, 0.0, n - 1.0);
  float gy = clamp((v + 1.0) * 0.5 * n - 0.5, 0.0, n - 1.0);
  int j0 = min(int(floor(gx)), GS_GRID - 2);
  int i0 = min(int(floor(gy)), GS_GRID - 2);
  float tx = gx - float(j0);
  float ty = gy - float(i0);
  int base = (face * GS_GRID + i0) * GS_GRID + j0;
  float b00 = gs_bit(vertex, base);
  float b01 = gs_bit(vertex, base + 1);
  float b10 = gs_bit(vertex, base + GS_GRID);
  float b11 = gs_bit(vertex, base + GS_GRID + 1);
  return mix(mix(b00, b01, tx), mix(b10, b11, tx), ty);
}

vec3 gs_level(int k, vec3 d)
{
  vec4 info = light.coeffs[GS_ROWS + 4 + k];
  int offset = int(info.x + 0.5);
  int w = int(info.y + 0.5);
  int h = int(info.z + 0.5);
  float theta = atan(length(d.xy), d.z); /* acos loses float32's precision near the poles */
  float phi = atan(d.y, d.x);
  float x = mod((0.5 - phi / (2.0 * GS_PI)) * float(w) - 0.5, float(w));
  float y = clamp(theta / GS_PI * float(h) - 0.5, 0.0, float(h - 1));
  int x0 = int(floor(x)) % w;
  int y0 = int(floor(y));
  float tx = x - floor(x);
  float ty = y - float(y0);
  int x1 = (x0 + 1) % w;
  int y1 = min(y0 + 1, h - 1);
  vec3 top = mix(PRT_TEXEL(prefiltered_tex, offset + y0 * w + x0).rgb,
                 PRT_TEXEL(prefiltered_tex, offset + y0 * w + x1).rgb, tx);
  vec3 bottom = mix(PRT_TEXEL(prefiltered_tex, offset + y1 * w + x0).rgb,
                    PRT_TEXEL(prefiltered_tex, offset + y1 * w + x1).rgb, tx);
  return mix(top, bottom, ty);
}

/* the lookup rotation applied to a world direction */
vec3 gs_turn(vec3 r)
{
  return normalize(vec3(dot(light.coeffs[GS_ROWS + 1].xyz, r),
                        dot(light.coeffs[GS_ROWS + 2].xyz, r),
                        dot(light.coeffs[GS_ROWS + 3].xyz, r)));
}

/* where a lookup reads (sharp.lookup_reflect, principled.lookup_direction): R turned by `turn`
 * toward the normal in their plane (to the lobe's mean direction, off R at grazing views), at
 * most to the normal; R itself where it is the normal. No acos of mu: float32 loses it near 1. */
vec3 gs_lookup_dir(vec3 normal, vec3 r, float mu, float turn)
{
  vec3 toward = normal - mu * r;
  float toward_length = length(toward);
  if (toward_length <= 1e-9) {
    return r;
  }
  float t = min(max(turn, 0.0), atan(toward_length, mu));
  return cos(t) * r + sin(t) * (toward / toward_length);
}

/* PF(R, r): the World turned by the lookup rotation, linear between the levels about r (in
 * alpha^2 from the mirror level) */
vec3 gs_prefiltered(vec3 r, float roughness)
{
  vec3 d = gs_turn(r);
  float rough = clamp(roughness, 0.0, 1.0);
  int upper = GS_LEVELS - 1;
  for (int k = 1; k < GS_LEVELS; k++) {
    if (light.coeffs[GS_ROWS + 4 + k].w > rough) {
      upper = k;
      break;
    }
  }
  float r0 = light.coeffs[GS_ROWS + 4 + upper - 1].w;
  float r1 = light.coeffs[GS_ROWS + 4 + upper].w;
  float t = clamp((rough - r0) / (r1 - r0), 0.0, 1.0);
  if (upper == 1) {
    /* from the mirror: linear in alpha^2 (the lobe's tails), as prefilter.lookup */
    float a = pow(max(rough, 0.02), 4.0);
    float a0 = pow(max(r0, 0.02), 4.0);
    float a1 = pow(max(r1, 0.02), 4.0);
    t = clamp((a - a0) / (a1 - a0), 0.0, 1.0);
  }
  return mix(gs_level(upper - 1, d), gs_level(upper, d), t);
}

/* v(R), as sharp.lobe_visibility: the bits at 4 rings of 6 taps about R (ring i at the angle
 * holding (i + 1/2) / 4 of the GGX lobe's weight, at least half a texel; odd rings turned by
 * half a step), averaged over the taps above the horizon of `normal` weighted by the World's
 * luminance there in the blurred level nearest 0.4 of the roughness (a black World: equal
 * weights; no tap above the horizon: the bits at R); y: the same taps unweighted (the share of
 * the lobe's directions, what shadows the detail a pixel's own reflection adds). Without
 * `weighted` the World is not read and x is y (a rough material's lookups need y alone). */
vec2 gs_lobe_visibility(int vertex, vec3 r, float roughness, vec3 normal, bool weighted)
{
  float alpha = max(roughness, 0.02) * max(roughness, 0.02);
  float texel = GS_PI / (4.0 * float(GS_GRID));
  vec3 helper = abs(r.z) < 0.9 ? vec3(0.0, 0.0, 1.0) : vec3(1.0, 0.0, 0.0);
  vec3 t = normalize(cross(helper, r));
  vec3 b = cross(r, t);
  int level = 1;
  float best = 1e30;
  for (int k = 1; k < GS_LEVELS; k++) {
    float gap = abs(light.coeffs[GS_ROWS + 4 + k].w - 0.4 * roughness);
    if (gap < best) {
      best = gap;
      level = k;
    }
  }
  float lit_sum = 0.0;
  float lit_bits = 0.0;
  float count = 0.0;
  float bits = 0.0;
  for (int i = 0; i < 4; i++) {
    float q = (float(i) + 0.5) / 4.0;
    float radius = max(2.0 * atan(alpha * sqrt(q / (1.0 - q))), texel);
    for (int k = 0; k < 6; k++) {
      float angle = 2.0 * GS_PI * (float(k) + 0.5 * float(i % 2)) / 6.0;
      vec3 tap = cos(radius) * r + sin(radius) * (cos(angle) * t + sin(angle) * b);
      if (dot(tap, normal) > 0.0) {
        float seen = gs_visible(vertex, tap);
        float lum = weighted ? max(dot(gs_level(level, gs_turn(tap)), vec3(0.2126, 0.7152, 0.0722)), 0.0) : 0.0;
        lit_sum += lum;
        lit_bits += lum * seen;
        count += 1.0;
        bits += seen;
      }
    }
  }
  float plain = count > 0.0 ? bits / count : gs_visible(vertex, r);
  return vec2(lit_sum > 0.0 ? lit_bits / lit_sum : plain, plain);
}
#endif

vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
{
  vec3 irradiance = prt_sh_irradiance(vertex); /* the diffuse vectors (sh_irradiance.glsl) */
  vec4 info = PRT_TEXEL(vertex_tex, vertex * GS_VTEXELS);
  int cluster = int(info.x + 0.5);
  int material = int(info.y + 0.5);

  float mu = dot(normal, to_eye);
  int i0;
  float t;
  gs_mu_cell(mu, i0, t);
  vec4 spec_albedo = mix(gs_material(material, i0, 0), gs_material(material, i0 + 1, 0), t);
  vec4 dielectric = mix(gs_material(material, i0, 1), gs_material(material, i0 + 1, 1), t);

  float weight = (1.0 - spec_albedo.w) * (1.0 - max(dielectric.r, max(dielectric.g, dielectric.b)));
  vec3 radiance = albedo * weight / GS_PI * max(irradiance, vec3(0.0));
  if (mu <= 0.0 || max(spec_albedo.r, max(spec_albedo.g, spec_albedo.b)) <= 0.0) {
    /* facing away from the eye, or a material without a specular layer (a region the bake
     * draws diffuse: regions_for): no specular part, and none of its cost */
    return radiance;
  }

  /* the lobe in world SH per channel: the table's zonal harmonics about the local directions
   * d_k, turned into the vertex's frame (tangent toward the eye, normal x tangent, normal) */
  vec3 side = to_eye - mu * normal;
  float side_length = length(side);
  if (side_length <= 1e-6) {
    vec3 helper = abs(normal.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0);
    side = helper - dot(helper, normal) * normal;
    side_length = length(side);
  }
  vec3 tangent = side / side_length;
  vec3 bitangent = cross(normal, tangent);
  vec3 lobe[GS_N];
  for (int i = 0; i < GS_N; i++) {
    lobe[i] = vec3(0.0);
  }
  float y[GS_N];
  for (int k = 0; k < GS_K; k++) {
    vec3 d = PRT_TEXEL(material_tex, GS_MU_TEXELS + k).xyz;
    gs_sh(normalize(d.x * tangent + d.y * bitangent + d.z * normal), y);
    for (int l = 0; l <= GS_LMAX; l++) {
      int slot = 2 + k * (GS_LMAX + 1) + l;
      vec3 w = mix(gs_material(material, i0, slot).rgb, gs_material(material, i0 + 1, slot).rgb, t);
      for (int m = -l; m <= l; m++) {
        lobe[l * (l + 1) + m] += w * y[l * (l + 1) + m];
      }
    }
  }

  /* the lobe dotted with T L = mean L + sum_j w_j basis_j L of the vertex's cluster */
  vec3 transferred = vec3(0.0);
  int width = int(light.params.y);
  for (int j = 0; j <= GS_NV; j++) {
    float w = 1.0;
    if (j > 0) {
      w = PRT_TEXEL(vertex_tex, vertex * GS_VTEXELS + 1 + (j - 1) / 4)[(j - 1) % 4];
    }
    /* a block never straddles a row: its row and column once, then consecutive texels */
    int start = (cluster * (GS_NV + 1) + j) * GS_BLOCK;
    int column = start % width;
    int row = start / width;
    vec3 sum = vec3(0.0);
    for (int i = 0; i < GS_N; i++) {
      sum += lobe[i] * PRT_TEXEL_AT(cluster_tex, column + i, row).rgb;
    }
    transferred += w * sum;
  }
#ifdef GS_SHARP
  /* a material whose World is the lookup alone (sharp.py): the World's reflection along R,
   * shadowed by the lobe's visibility (per pixel where the variant draws it so:
   * prt_vertex_specular, prt_pixel_specular); the blocked part scaled to the sharp lobe's
   * blocked share where the SH lobe is wider (sharp.blocked_scale) */
  vec4 own = mix(gs_material(material, i0, GS_MTEXELS - 1), gs_material(material, i0 + 1, GS_MTEXELS - 1), t);
  if (own.w >= 0.0 && dielectric.w > 0.5) {
    vec2 turn = mix(gs_material(material, i0, GS_MTEXELS - 2).xy, gs_material(material, i0 + 1, GS_MTEXELS - 2).xy, t);
    vec3 mirror = 2.0 * mu * normal - to_eye;
    vec3 r = gs_lookup_dir(normal, mirror, mu, turn.x);
    float lobe_roughness = gs_material(material, 0, 2).w;
    bool wider = own.w < lobe_roughness - 1e-6;
#ifdef PRT_PIXEL_SPECULAR
    float sharp_open = wider ? gs_lobe_visibility(vertex, r, own.w, normal, false).y : 1.0;
#else
    vec2 v = gs_lobe_visibility(vertex, r, own.w, normal, true);
    radiance += own.rgb * v.x * gs_prefiltered(r, own.w);
    float sharp_open = v.y;
#endif
    if (wider) {
      float wide_open = gs_lobe_visibility(vertex, gs_lookup_dir(normal, mirror, mu, turn.y), lobe_roughness, normal, false).y;
      transferred *= min((1.0 - sharp_open) / max(1.0 - wide_open, 1e-3), GS_BLOCKED_MAX);
    }
  }
#endif
  radiance += max(transferred, vec3(0.0));
  return radiance;
}

#ifdef GS_SHARP
/* The vertex stage's share of the lookups drawn per pixel (PRT_PIXEL_SPECULAR): the share of
 * the lobe's directions that see the sky, v_d(R), at the vertex (x, interpolated across the
 * triangle) and the material's own roughness (y; -1: none), and in `base` what is taken off the
 * pixel's lookup (interpolated; sharp.py): where the lookup adds detail over the SH lobe,
 * v_d(R) E_r PF(R, r) at the vertex's own reflection; where it is the World alone,
 * (v_d - v(R)) E_r PF(R, r), so that at the vertex the pixel is v(R) E_r PF(R, r), the share of
 * the lobe's light, as prt_radiance; `material` its row, for the fragment stage. */
vec4 prt_vertex_specular(int vertex, vec3 normal, vec3 to_eye, out int material, out vec3 base)
{
  material = int(PRT_TEXEL(vertex_tex, vertex * GS_VTEXELS).y + 0.5);
  float roughness = gs_material(material, 0, GS_MTEXELS - 1).w;
  float mu = dot(normal, to_eye);
  base = vec3(0.0);
  if (roughness < 0.0 || mu <= 0.0) {
    return vec4(0.0, roughness, 0.0, 0.0);
  }
  int i0;
  float t;
  gs_mu_cell(mu, i0, t);
  float turn = mix(gs_material(material, i0, GS_MTEXELS - 2).x, gs_material(material, i0 + 1, GS_MTEXELS - 2).x, t);
  vec3 r = gs_lookup_dir(normal, 2.0 * mu * normal - to_eye, mu, turn);
  /* the lookup alone: the pixels' reflections shadowed by the share of the lobe's directions,
   * less what the share of its light takes off at the vertex; over the SH lobe: less the
   * vertex's own lookup (the share of its light not needed) */
  bool alone = gs_material(material, 0, 1).w >= 0.5;
  vec2 v = gs_lobe_visibility(vertex, r, roughness, normal, alone);
  vec3 albedo = mix(gs_material(material, i0, GS_MTEXELS - 1).rgb, gs_material(material, i0 + 1, GS_MTEXELS - 1).rgb, t);
  base = (alone ? v.y - v.x : v.y) * albedo * gs_prefiltered(r, roughness);
  return vec4(v.y, roughness, 0.0, 0.0);
}

/* The fragment stage's: the albedo at the pixel's view cosine times v times PF at the pixel's
 * reflection vector (the interpolated normal, or a normal map's), at the material's own
 * roughness. */
vec3 prt_pixel_specular(int material, vec4 sharp, vec3 normal, vec3 to_eye)
{
  float mu = dot(normal, to_eye);
  if (sharp.y < 0.0 || mu <= 0.0) {
    return vec3(0.0);
  }
  int i0;
  float t;
  gs_mu_cell(mu, i0, t);
  vec3 albedo = mix(gs_material(material, i0, GS_MTEXELS - 1).rgb, gs_material(material, i0 + 1, GS_MTEXELS - 1).rgb, t);
  float turn = mix(gs_material(material, i0, GS_MTEXELS - 2).x, gs_material(material, i0 + 1, GS_MTEXELS - 2).x, t);
  vec3 r = gs_lookup_dir(normal, 2.0 * mu * normal - to_eye, mu, turn);
  return albedo * sharp.x * gs_prefiltered(r, sharp.y);
}
#endif
