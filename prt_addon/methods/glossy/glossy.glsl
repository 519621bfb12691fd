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
 *   (specular albedo rgb, metallic), (dielectric albedo rgb, 0), and per direction k and band l
 *   the zonal weight rgb at 2 + k (GS_LMAX + 1) + l (brdf.py, LobeTable).
 * cluster_tex (per object, remade when the light turns): texel (cluster * (GS_NV + 1) + j) *
 *   GS_BLOCK + i holds coefficient i < GS_N of the cluster's mean (j = 0) or basis vector j
 *   applied to the rotated light, rgb (GS_BLOCK: GS_N rounded up to a power of two).
 * The lobe is evaluated in the real SH of prt_addon/sh.py (index l(l+1)+m, no Condon-Shortley
 * phase, Z up). */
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

vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
{
  vec3 irradiance = prt_sh_irradiance(vertex); /* the diffuse vectors (sh_irradiance.glsl) */
  vec4 info = PRT_TEXEL(vertex_tex, vertex * GS_VTEXELS);
  int cluster = int(info.x + 0.5);
  int material = int(info.y + 0.5);

  /* the material's tables at this view cosine, linear between the grid's cosines (the cell
   * from the grid's sine spacing, then checked against its ends) */
  float mu = dot(normal, to_eye);
  float muc = clamp(mu, gs_mu_grid(0), 1.0);
  float spacing = 0.98 / float(GS_NMU - 1);
  int i0 = clamp(int(floor((asin(muc) / (0.5 * GS_PI) - 0.02) / spacing)), 0, GS_NMU - 2);
  if (i0 > 0 && muc < gs_mu_grid(i0)) {
    i0 -= 1;
  }
  else if (i0 < GS_NMU - 2 && muc >= gs_mu_grid(i0 + 1)) {
    i0 += 1;
  }
  float m0 = gs_mu_grid(i0);
  float t = (muc - m0) / (gs_mu_grid(i0 + 1) - m0);
  vec4 spec_albedo = mix(gs_material(material, i0, 0), gs_material(material, i0 + 1, 0), t);
  vec4 dielectric = mix(gs_material(material, i0, 1), gs_material(material, i0 + 1, 1), t);

  float weight = (1.0 - spec_albedo.w) * (1.0 - max(dielectric.r, max(dielectric.g, dielectric.b)));
  vec3 radiance = albedo * weight / GS_PI * max(irradiance, vec3(0.0));
  if (mu <= 0.0) {
    return radiance; /* facing away from the eye: no specular part */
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
  return radiance + max(transferred, vec3(0.0));
}
