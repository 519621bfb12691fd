/* PRT shader, fragment stage: the interpolated per-vertex radiance (or the interpolated light
 * times the albedo image, PRT_ALBEDO_MAP), opaque; through the scene's view transform when drawn
 * into a 3D view (PRT_DISPLAY_LUT, display_lut.glsl). */
void main()
{
#ifdef PRT_ALBEDO_MAP
  /* the receiver's own albedo per pixel (bridge/albedo_map.py), the rest per vertex */
  vec3 radiance = max(v_color + v_light * prt_uv_image(albedo_tex, v_uv), vec3(0.0));
#  ifdef PRT_EMISSION_MAP
  radiance += prt_uv_image(emission_tex, v_uv) * light.params.x;
#  endif
#else
  vec3 radiance = v_color;
#endif
  frag_color = vec4(prt_display(radiance), 1.0);
}
