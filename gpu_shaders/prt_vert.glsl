/* PRT shader, vertex stage shared by every transfer method. The method's GLSL (included
 * before this one, from the method's package: GPUPayload.source) defines
 *   vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
 * the outgoing linear radiance of a vertex under the lighting block, given its world-space
 * position and unit normal and the unit direction towards the viewer. This stage applies the
 * exposure multiplier and clamps at 0 (SH ringing can dip below); with an albedo image
 * (PRT_ALBEDO_MAP) it passes the light and the UV on, and the fragment stage multiplies and
 * clamps per pixel. With per-pixel lights (PRT_PIXEL_LIGHTS) it passes the light so too, and the
 * world position, normal and albedo, for the fragment stage to add their direct light and the
 * material's specular layer. A method with a per-pixel part (PRT_PIXEL_SPECULAR: glossy
 * reflections of the World) passes what that part needs of the vertex (v_specular) and what it
 * replaces of the vertex's radiance (v_specular_base), and the fragment stage adds the one less
 * the other. */
void main()
{
  vec3 world = (model * vec4(pos, 1.0)).xyz;
  vec3 normal = normalize(mat3(normal_matrix) * nor);
  /* light.eye: w = 1 a perspective eye point, w = 0 the direction towards an orthographic viewer */
  vec3 to_eye = light.eye.w > 0.5 ? normalize(light.eye.xyz - world) : normalize(light.eye.xyz);
#if defined(PRT_ALBEDO_MAP) || defined(PRT_PIXEL_LIGHTS)
  /* the albedo is multiplied per pixel (prt_frag.glsl): the radiance for an albedo of 1, less
   * what an albedo of 0 leaves (a specular part) where the method is affine in it */
  vec3 lit = prt_radiance(vidx, vec3(1.0), world, normal, to_eye);
#  ifdef PRT_ALBEDO_AFFINE
  vec3 base = prt_radiance(vidx, vec3(0.0), world, normal, to_eye);
#  else
  vec3 base = vec3(0.0);
#  endif
  v_color = (base + emission) * light.params.x;
  v_light = (lit - base + emitted / 3.14159265358979) * light.params.x;
#  ifdef PRT_ALBEDO_MAP
  v_uv = uv;
#  endif
#else
  /* the method's radiance, clamped (SH ringing), and what is added to it: the object's own
   * emission and the light of the scene's emitters it reflects (diffuse) */
  v_color = max(prt_radiance(vidx, albedo, world, normal, to_eye) * light.params.x, vec3(0.0)) +
            (emission + albedo * emitted / 3.14159265358979) * light.params.x;
#endif
#if defined(PRT_PIXEL_LIGHTS) || defined(PRT_PIXEL_SPECULAR)
  /* the per-pixel lights (prt_shadow.glsl) and the method's per-pixel part need the surface
   * where the fragment is */
  v_world = world;
  v_normal = normal;
#endif
#ifdef PRT_PIXEL_LIGHTS
  v_albedo = albedo;
#endif
#ifdef PRT_PIXEL_SPECULAR
  /* what the method's per-pixel part needs of the vertex (GPUPayload.pixel_specular) */
  int material_row;
  vec3 specular_base;
  v_specular = prt_vertex_specular(vidx, normal, to_eye, material_row, specular_base);
  v_specular_base = specular_base * light.params.x;
  v_material = material_row;
#endif
#ifdef PRT_READBACK
  /* one pixel per vertex, row-major in a framebuffer params.z pixels wide (tests, read-back) */
  int w = int(light.params.z);
  vec2 pixel = vec2(float(vidx % w) + 0.5, float(vidx / w) + 0.5);
  gl_Position = vec4(pixel / vec2(float(w), light.params.w) * 2.0 - 1.0, 0.0, 1.0);
  gl_PointSize = 1.0;
#else
  gl_Position = light.view_projection * vec4(world, 1.0);
  /* A tiny depth bias towards the viewer: the same surface drawn by Blender underneath loses the
   * depth test to ours instead of z-fighting, while other objects still occlude it. */
  gl_Position.z -= 2e-5 * gl_Position.w;
#endif
}
