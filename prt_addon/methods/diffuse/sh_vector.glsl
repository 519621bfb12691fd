/* Diffuse SH transfer vectors (unshadowed, shadowed and interreflected transfer): radiance =
 * albedo / pi * (transfer . lighting), the irradiance of sh_irradiance.glsl (included before
 * this file). Diffuse: position, normal and view are baked into the transfer or unused. */
vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
{
  return albedo * prt_sh_irradiance(vertex) / 3.14159265358979;
}
