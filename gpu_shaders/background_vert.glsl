/* Environment background, vertex stage: one triangle covering the screen, on the far plane. */
void main()
{
  v_ndc = pos;
  gl_Position = vec4(pos, 1.0, 1.0);
}
