void main()
{
  frag_color = vec4(v_depth, 0.0, 0.0, 1.0);
}
