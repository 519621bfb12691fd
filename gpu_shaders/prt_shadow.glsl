/* Per-pixel direct light of the brightest lights through their shadow maps (PRT_PIXEL_LIGHTS;
 * prt_addon/shadowmap.py). A map stores per texel the depth of the caster nearest the light.
 * The receiver's depth is compared at each texel against the plane of its triangle there
 * (receiver-plane depth bias: no acne at grazing light, about a texel of gap at contacts), four
 * texels filtered bilinearly per tap (percentage-closer filtering); the soft edge of a light of
 * angular radius r is the filter over the disc of radius (receiver - blocker distance) tan r,
 * the blocker's distance the mean depth of the blockers found around the receiver (Fernando
 * 2005, percentage-closer soft shadows), the disc in world units along each of the map's axes
 * (their texels differ where the casters' bounds are long one way across the light). Maps
 * shadow_0 .. shadow_{PRT_MAX_MAPS - 1}. */
#define PRT_MAX_FILTER 24.0 /* texels: the widest soft edge (along each axis) */

float prt_map_depth(int k, ivec2 at)
{
  if (k == 1) {
    return texelFetch(shadow_1, at, 0).r;
  }
  if (k == 2) {
    return texelFetch(shadow_2, at, 0).r;
  }
  if (k == 3) {
    return texelFetch(shadow_3, at, 0).r;
  }
  return texelFetch(shadow_0, at, 0).r;
}

/* lit share of the four texels around map position f (in texels), the receiver at depth z
 * there with depth gradient g per texel, less eps */
float prt_shadow_tap(int k, vec2 f, float z, vec2 g, float eps)
{
  int last = int(shadow.params.y) - 1;
  vec2 c = f - 0.5;
  vec2 base = floor(c);
  vec2 t = c - base;
  float lit[4];
  for (int j = 0; j < 4; j++) {
    ivec2 at = ivec2(base) + ivec2(j % 2, j / 2);
    float expect = z + dot(g, vec2(at) + 0.5 - f) - eps;
    lit[j] = (expect <= prt_map_depth(k, clamp(at, ivec2(0), ivec2(last)))) ? 1.0 : 0.0;
  }
  return mix(mix(lit[0], lit[1], t.x), mix(lit[2], lit[3], t.x), t.y);
}

float prt_light_seen(int k, vec3 world, vec3 geometric)
{
  float texel = shadow.direction[k].w; /* world size of a texel */
  float per_world = shadow.energy[k].w; /* depth units per world unit */
  float size = shadow.params.y;
  mat4 m = shadow.lookup[k];
  vec3 q = (m * vec4(world + geometric * (0.5 * min(shadow.shape[k].y, shadow.shape[k].z)), 1.0)).xyz;
  vec2 f = q.xy * size;
  /* the receiver's plane: the depth change per texel step along s and t */
  vec3 row_s = vec3(m[0][0], m[1][0], m[2][0]) * size;
  vec3 row_t = vec3(m[0][1], m[1][1], m[2][1]) * size;
  vec3 row_z = vec3(m[0][2], m[1][2], m[2][2]);
  mat3 rows = transpose(mat3(row_s, row_t, geometric));
  vec2 g = vec2(0.0);
  if (abs(determinant(rows)) > 1e-12 * size * size) {
    mat3 solve = inverse(rows);
    g = vec2(dot(row_z, solve[0]), dot(row_z, solve[1]));
  }
  float steep = 20.0 * texel * per_world; /* at most about tan 87 degrees */
  g = clamp(g, vec2(-steep), vec2(steep));
  float eps = texel * per_world;
  float spread = shadow.shape[k].x; /* tan of the light's angular radius */
  /* texels per world unit along s and t: the map's texels are not square where the casters'
   * bounds are long one way across the light, and the light's disc is round in the world */
  vec2 per_texel = 1.0 / max(shadow.shape[k].yz, vec2(1e-30));
  vec2 reach = min(q.z / per_world * spread * per_texel, vec2(PRT_MAX_FILTER));
  vec2 radius = vec2(0.0);
  if (max(reach.x, reach.y) > 0.5) {
    float found = 0.0;
    float sum = 0.0;
    for (int j = 0; j < 25; j++) { /* 5 x 5 over the reach, the receiver's own texel among them */
      vec2 o = (vec2(float(j % 5), float(j / 5)) - 2.0) / 2.0 * reach;
      ivec2 at = ivec2(floor(f + o));
      float stored = prt_map_depth(k, clamp(at, ivec2(0), ivec2(int(size) - 1)));
      if (stored < q.z + dot(g, vec2(at) + 0.5 - f) - eps) {
        found += 1.0;
        sum += stored;
      }
    }
    if (found > 0.0) {
      radius = clamp(max(q.z - sum / found, 0.0) / per_world * spread * per_texel, vec2(0.0), vec2(PRT_MAX_FILTER));
    }
  }
  if (max(radius.x, radius.y) < 0.5) {
    return prt_shadow_tap(k, f, q.z, g, eps);
  }
  /* n x n bilinear taps over the rectangle of the disc's area in texels, at most about 2 texels
   * apart (up to 8 x 8: a wider edge is sampled more sparsely) */
  vec2 half_side = 0.886 * radius;
  int n = int(clamp(ceil(max(half_side.x, half_side.y)), 2.0, 8.0));
  float lit = 0.0;
  for (int j = 0; j < n * n; j++) {
    vec2 o = ((vec2(float(j % n), float(j / n)) + 0.5) / float(n) - 0.5) * (2.0 * half_side);
    lit += prt_shadow_tap(k, f + o, q.z + dot(g, o), g, eps);
  }
  return lit / float(n * n);
}

vec3 prt_pixel_lights(vec3 world, vec3 normal, vec3 geometric, vec3 to_eye, out vec3 highlight)
{
  /* sum over the per-pixel lights of E max(0, n . d) V: irradiance, before albedo / pi; and in
   * highlight, of E V f(d, v) max(0, n . d): the specular layer's (prt_layer.glsl) */
  vec3 sum = vec3(0.0);
  highlight = vec3(0.0);
  float mu_o = dot(normal, to_eye);
  float comp = prt_layer_at(mu_o).a;
  int count = int(shadow.params.x);
  for (int k = 0; k < PRT_MAX_MAPS; k++) {
    if (k >= count) {
      break;
    }
    vec3 d = shadow.direction[k].xyz;
    float cosine = dot(normal, d);
    if (cosine > 0.0) {
      vec3 seen = prt_light_seen(k, world, geometric) * shadow.energy[k].rgb;
      sum += seen * cosine;
      highlight += seen * prt_point_specular(normal, to_eye, d, mu_o, comp);
    }
  }
  return sum;
}
