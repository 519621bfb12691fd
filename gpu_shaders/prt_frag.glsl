/* PRT shader, fragment stage: the interpolated per-vertex radiance, opaque; through the scene's
 * view transform when drawn into a 3D view (PRT_DISPLAY_LUT, display_lut.glsl). */
void main()
{
  frag_color = vec4(prt_display(v_color), 1.0);
}
