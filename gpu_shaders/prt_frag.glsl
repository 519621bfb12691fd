/* PRT shader, fragment stage: the interpolated per-vertex radiance (or the interpolated light
 * times the albedo image, PRT_ALBEDO_MAP) plus the direct light of the per-pixel lights
 * (PRT_PIXEL_LIGHTS, prt_shadow.glsl) with the specular layer of the object's material over it
 * (prt_layer.glsl), opaque; through the scene's view transform when drawn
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
  /* the method's per-pixel part at this pixel's normal and view (glossy: sharp reflections) */
  vec3 pixel_normal = normalize(v_normal);
  vec3 pixel_eye = light.eye.w > 0.5 ? normalize(light.eye.xyz - v_world) : normalize(light.eye.xyz);
  radiance += max(prt_pixel_specular(v_material, v_specular, pixel_normal, pixel_eye), vec3(0.0)) * light.params.x;
#endif
  frag_color = vec4(prt_display(radiance), 1.0);
}
