/* Clay shader, vertex stage: world-space normal and colour to the fragment stage.
 * Inputs: pos (object space), nor (object space), color (linear RGB albedo).
 * Push constants: model (object to world), normal_matrix (inverse transpose of model). */
void main()
{
  v_normal = normalize(mat3(normal_matrix) * nor);
  v_albedo = color;
  gl_Position = params.view_projection * (model * vec4(pos, 1.0));
}
