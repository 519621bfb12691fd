/* PRT shader, fragment stage: the interpolated per-vertex radiance, opaque. */
void main()
{
  frag_color = vec4(v_color, 1.0);
}
