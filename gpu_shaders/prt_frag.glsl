/* PRT shader, fragment stage: the interpolated per-vertex radiance (or the interpolated light
 * times the albedo image, PRT_ALBEDO_MAP) plus the direct light of the per-pixel lights
 * (PRT_PIXEL_LIGHTS, prt_shadow.glsl), opaque; through the scene's view transform when drawn
 * into a 3D view (PRT_DISPLAY_LUT, display_lut.glsl). */
void main()
{
#ifdef PRT_PIXEL_LIGHTS
  /* the brightest lights' direct light per pixel, through their shadow maps */
  vec3 normal = normalize(v_normal);
  /* the triangle's own normal (the plane the shadow map rasterised), on the shading normal's side */
  vec3 geometric = cross(dFdx(v_world), dFdy(v_world));
  float length_g = length(geometric);
  geometric = length_g > 0.0 ? geometric / length_g : normal;
  geometric = dot(geometric, normal) < 0.0 ? -geometric : geometric;
  vec3 direct = prt_pixel_lights(v_world, normal, geometric) * (light.params.x / 3.14159265358979);
#else
  vec3 direct = vec3(0.0);
#endif
#ifdef PRT_ALBEDO_MAP
  /* the receiver's own albedo per pixel (bridge/albedo_map.py), the rest per vertex */
  vec3 radiance = max(v_color + (v_light + direct) * prt_uv_image(albedo_tex, v_uv), vec3(0.0));
#  ifdef PRT_EMISSION_MAP
  radiance += prt_uv_image(emission_tex, v_uv) * light.params.x;
#  endif
#elif defined(PRT_PIXEL_LIGHTS)
  vec3 radiance = v_color + direct * v_albedo;
#else
  vec3 radiance = v_color;
#endif
  frag_color = vec4(prt_display(radiance), 1.0);
}
