/* Environment background, fragment stage: the view direction through this pixel, turned as the
 * Mapping node turns the lookup vector (Rz(params.x) d), looked up in an equirectangular texture
 * laid out as Blender's Environment Texture (row 0 at the top, +X at the centre); through the
 * scene's view transform in a 3D view (PRT_DISPLAY_LUT, display_lut.glsl). */
void main()
{
  vec4 far = inv_view_projection * vec4(v_ndc, 1.0, 1.0);
  vec4 near = inv_view_projection * vec4(v_ndc, -1.0, 1.0);
  vec3 d = normalize(far.xyz / far.w - near.xyz / near.w);
  float c = cos(params.x), s = sin(params.x);
  vec3 l = vec3(c * d.x - s * d.y, s * d.x + c * d.y, d.z);
  float u = fract(0.5 - atan(l.y, l.x) / 6.28318530717959);
  float v = 0.5 + asin(clamp(l.z, -1.0, 1.0)) / 3.14159265358979;
  vec3 radiance = texture(env_tex, vec2(u, 1.0 - v)).rgb;
  frag_color = vec4(prt_display(max(radiance, vec3(0.0)) * params.y), 1.0);
}
