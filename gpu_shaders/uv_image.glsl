/* An image in UV space sampled bilinearly and repeating, from its texels (texelFetch), so the
 * result does not depend on the sampler state a Blender version gives a Python texture: texel
 * centres at (i + 0.5) / size, as the bake (bridge/albedo_map.py) lays them out. */
vec3 prt_uv_image(sampler2D image, vec2 uv)
{
  vec2 size = vec2(textureSize(image, 0));
  vec2 p = uv * size - 0.5;
  vec2 base = floor(p);
  vec2 f = p - base;
  ivec2 a = ivec2(mod(base, size));
  ivec2 b = ivec2(mod(base + 1.0, size));
  vec3 c00 = texelFetch(image, ivec2(a.x, a.y), 0).rgb;
  vec3 c10 = texelFetch(image, ivec2(b.x, a.y), 0).rgb;
  vec3 c01 = texelFetch(image, ivec2(a.x, b.y), 0).rgb;
  vec3 c11 = texelFetch(image, ivec2(b.x, b.y), 0).rgb;
  return mix(mix(c00, c10, f.x), mix(c01, c11, f.x), f.y);
}
