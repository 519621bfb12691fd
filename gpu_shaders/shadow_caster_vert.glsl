/* Shadow-map caster (gpu_shaders/shadows.py): the depth from the light, 0 nearest it. */
void main()
{
  gl_Position = caster_clip * model * vec4(pos, 1.0);
  v_depth = gl_Position.z * 0.5 + 0.5;
}
