/* The scene's view transform for drawing into a 3D view's overlay (see gpu_shaders/display.py).
 * display_lut: LUT_SIZE^3 display-encoded colours of scene-linear inputs sampled on a
 * log2(x + 2^LUT_LOG2_MIN) axis per channel; the result is raised to OVERLAY_GAMMA because
 * Blender shows the overlay as written^(1/2.2). */
#ifdef PRT_DISPLAY_LUT
vec3 prt_display(vec3 radiance)
{
  float offset = exp2(LUT_LOG2_MIN);
  vec3 t = (log2(max(radiance, vec3(0.0)) + offset) - LUT_LOG2_MIN) / (LUT_LOG2_MAX - LUT_LOG2_MIN);
  vec3 uvw = (clamp(t, 0.0, 1.0) * (LUT_SIZE - 1.0) + 0.5) / LUT_SIZE;
  vec3 encoded = texture(display_lut, uvw).rgb;
  return pow(clamp(encoded, 0.0, 1.0), vec3(OVERLAY_GAMMA));
}
#else
vec3 prt_display(vec3 radiance)
{
  return radiance;
}
#endif
