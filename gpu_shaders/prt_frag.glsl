/* PRT shader, fragment stage: the interpolated per-vertex radiance (or the interpolated light
 * times the albedo image, PRT_ALBEDO_MAP) plus the direct light of the per-pixel lights
 * (PRT_PIXEL_LIGHTS, prt_shadow.glsl) with the specular layer of the object's material over it
 * (prt_layer.glsl), opaque; through the scene's view transform when drawn
 * into a 3D view (PRT_DISPLAY_LUT, display_lut.glsl). With a normal map (PRT_NORMAL_MAP) what
 * is per pixel (the lights, the method's per-pixel part) shades by the image's normal. */
#ifdef PRT_NORMAL_MAP
/* The shading normal at this pixel: the object-space image (bridge/normal_map.py) to world. */
vec3 prt_shading_normal(vec3 smooth_normal)
{
  vec3 n = mat3(normal_matrix) * prt_uv_image(normal_tex, v_uv);
  float len = length(n);
  return len > 1e-6 ? n / len : smooth_normal;
}

/* The normal bent towards the geometric one until the view's mirror direction leaves the
 * surface at least min(0.9 I.Ng, 0.01) above it, as Cycles' specular closures do
 * (prt_addon/normals.py: valid_reflection, the same closed form). */
vec3 prt_valid_reflection(vec3 n, vec3 ng, vec3 to_eye)
{
  float iz = dot(to_eye, ng);
  float t = min(0.9 * max(iz, 0.0), 0.01);
  if (2.0 * dot(n, to_eye) * dot(n, ng) - iz >= t) {
    return n;
  }
  vec3 across = n - dot(n, ng) * ng;
  vec3 side = to_eye - iz * ng;
  vec3 x = length(across) > 1e-6 ? normalize(across) : (length(side) > 1e-6 ? normalize(side) : ng);
  float ix = dot(to_eye, x);
  float amplitude = max(length(vec2(iz, ix)), 1e-30);
  float phase = atan(ix, iz);
  float spread = acos(clamp(t / amplitude, -1.0, 1.0));
  float two_pi = 6.28318530717959;
  float r0 = mod(phase - spread, two_pi);
  float r1 = mod(phase + spread, two_pi);
  r0 = r0 <= 1e-6 ? two_pi : r0;
  r1 = r1 <= 1e-6 ? two_pi : r1;
  float a = 0.5 * min(r0, r1);
  return cos(a) * ng + sin(a) * x;
}
#endif

/* The triangle's own normal (the plane the shadow map rasterised), on the shading normal's side. */
vec3 prt_geometric_normal(vec3 world, vec3 normal)
{
  vec3 geometric = cross(dFdx(world), dFdy(world));
  float length_g = length(geometric);
  geometric = length_g > 0.0 ? geometric / length_g : normal;
  return dot(geometric, normal) < 0.0 ? -geometric : geometric;
}

void main()
{
#ifdef PRT_PIXEL_LIGHTS
  /* the brightest lights' direct light per pixel, through their shadow maps */
  vec3 normal = normalize(v_normal);
  vec3 geometric = prt_geometric_normal(v_world, normal);
#  ifdef PRT_NORMAL_MAP
  normal = prt_shading_normal(normal);
#  endif
  vec3 to_eye = light.eye.w > 0.5 ? normalize(light.eye.xyz - v_world) : normalize(light.eye.xyz);
  vec3 highlight;
  vec3 direct = prt_pixel_lights(v_world, normal, geometric, to_eye, highlight);
#  ifdef PRT_ALBEDO_MAP
  vec3 albedo = prt_uv_image(albedo_tex, v_uv);
#  else
  vec3 albedo = v_albedo;
#  endif
  /* the specular layer over the diffuse base (prt_layer.glsl): v_light is the transfer's light
   * for an albedo of 1, v_color what is added as it is (emission) */
  vec3 e = prt_layer_at(dot(normal, to_eye)).rgb;
  float base = 1.0 - max(e.r, max(e.g, e.b));
  vec3 lit = v_light + direct * (light.params.x / PRT_PI);
  vec3 radiance = v_color + lit * albedo * base + surface.layer.w * e * v_light + highlight * light.params.x;
#  ifdef PRT_EMISSION_MAP
  radiance += prt_uv_image(emission_tex, v_uv) * light.params.x;
#  endif
  radiance = max(radiance, vec3(0.0));
#elif defined(PRT_ALBEDO_MAP)
  /* the receiver's own albedo per pixel (bridge/albedo_map.py), the rest per vertex */
  vec3 radiance = max(v_color + v_light * prt_uv_image(albedo_tex, v_uv), vec3(0.0));
#  ifdef PRT_EMISSION_MAP
  radiance += prt_uv_image(emission_tex, v_uv) * light.params.x;
#  endif
#else
  vec3 radiance = v_color;
#endif
#ifdef PRT_PIXEL_SPECULAR
  /* the method's per-pixel part at this pixel's normal and view (glossy: the World's reflection) */
  vec3 pixel_normal = normalize(v_normal);
  vec3 pixel_eye = light.eye.w > 0.5 ? normalize(light.eye.xyz - v_world) : normalize(light.eye.xyz);
#  ifdef PRT_NORMAL_MAP
  pixel_normal = prt_valid_reflection(
      prt_shading_normal(pixel_normal), prt_geometric_normal(v_world, pixel_normal), pixel_eye);
#  endif
  /* what the pixel's lookup adds, less the vertices' own lookups interpolated (v_specular_base) */
  radiance = max(radiance + prt_pixel_specular(v_material, v_specular, pixel_normal, pixel_eye) * light.params.x
                 - v_specular_base, vec3(0.0));
#endif
  frag_color = vec4(prt_display(radiance), 1.0);
}
