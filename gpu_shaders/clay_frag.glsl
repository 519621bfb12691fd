/* Clay shader, fragment stage: Lambert key light plus a constant ambient term, in linear RGB,
 * scaled by the exposure multiplier. Output is scene-linear (no view transform applied). */
void main()
{
  vec3 n = normalize(v_normal);
  float lambert = max(dot(n, params.light_direction.xyz), 0.0);
  vec3 radiance = v_albedo * params.light_color.rgb * (params.light_color.a + lambert);
  frag_color = vec4(radiance * params.exposure.x, 1.0);
}
