/* The toy poster method (tests/toy_method): the unshadowed irradiance of the diffuse vectors
 * (the diffuse package's sh_irradiance.glsl, included before this file) through the contrast
 * curve E^2 / (E + 1). */
vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)
{
  vec3 e = max(prt_sh_irradiance(vertex), vec3(0.0));
  return albedo * e * e / (e + 1.0) / 3.14159265358979;
}
