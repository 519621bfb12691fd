/* PRT shader, vertex stage shared by every transfer method: the method's GLSL file (included
 * before this one, gpu_shaders/method_<name>.glsl) defines
 *   vec3 prt_radiance(int vertex, vec3 albedo)
 * the outgoing linear radiance of a vertex under the lighting block. This stage applies the
 * exposure multiplier and clamps at 0 (SH ringing can dip below). */
void main()
{
  v_color = max(prt_radiance(vidx, albedo) * light.params.x, vec3(0.0));
#ifdef PRT_READBACK
  /* one pixel per vertex, row-major in a framebuffer params.z pixels wide (tests, read-back) */
  int w = int(light.params.z);
  vec2 pixel = vec2(float(vidx % w) + 0.5, float(vidx / w) + 0.5);
  gl_Position = vec4(pixel / vec2(float(w), light.params.w) * 2.0 - 1.0, 0.0, 1.0);
  gl_PointSize = 1.0;
#else
  gl_Position = light.view_projection * (model * vec4(pos, 1.0));
  /* A tiny depth bias towards the viewer: the same surface drawn by Blender underneath loses the
   * depth test to ours instead of z-fighting, while other objects still occlude it. */
  gl_Position.z -= 2e-5 * gl_Position.w;
#endif
}
