/* The Principled BSDF's dielectric specular layer drawn over diffuse transfer with per-pixel
 * lights (PRT_PIXEL_LIGHTS; prt_addon/principled.py: layer_block, layer_table,
 * point_specular). Per pixel, at the view cosine mu_o: the layer's directional albedo E(mu_o)
 * (Fresnel, Specular Tint and the multiple-scattering compensation included) weights the diffuse
 * base by 1 - max_rgb E, as Cycles layers it; the light the transfer brings (sky, bounces) is
 * reflected by E (a rough lobe against light that varies slowly: the transfer's irradiance over
 * pi stands for the radiance about the reflection vector); the per-pixel lights' highlight is
 * GGX exactly: D G2 F / (4 mu_o) (1 + F_ms (1 - E_ss) / E_ss) per unit irradiance. */
#define PRT_PI 3.14159265358979

/* the layer's table at view cosine mu (brdf.MU_GRID = sin(linspace(0.02, 1, 24) pi / 2),
 * linear in mu between its nodes, as numpy's interp): rgb E(mu), a (1 - E_ss) / E_ss */
vec4 prt_layer_at(float mu)
{
  float m = clamp(mu, sin(0.01 * PRT_PI), 1.0);
  float x = clamp((asin(m) / (0.5 * PRT_PI) - 0.02) / 0.98 * 23.0, 0.0, 23.0);
  int i = min(int(floor(x)), 22);
  float m0 = sin((0.02 + 0.98 * float(i) / 23.0) * 0.5 * PRT_PI);
  float m1 = sin((0.02 + 0.98 * float(i + 1) / 23.0) * 0.5 * PRT_PI);
  float t = clamp((m - m0) / max(m1 - m0, 1e-9), 0.0, 1.0);
  return mix(surface.table[i], surface.table[i + 1], t);
}

/* unpolarized Fresnel reflectance of a dielectric boundary of relative IOR eta */
float prt_fresnel_dielectric(float c, float eta)
{
  float g2 = eta * eta - 1.0 + c * c;
  if (g2 < 0.0) {
    return 1.0;
  }
  float g = sqrt(g2);
  float a = (g - c) / max(g + c, 1e-30);
  float b = (c * (g + c) - 1.0) / max(c * (g - c) + 1.0, 1e-30);
  return clamp(0.5 * a * a * (1.0 + b * b), 0.0, 1.0);
}

/* the layer's Fresnel at cos(v, h): the real curve rescaled from F0 to 1, tinted at F0 */
vec3 prt_layer_fresnel(float vh)
{
  float f0 = surface.layer.z;
  if (f0 <= 0.0) {
    return vec3(0.0);
  }
  float s = clamp((prt_fresnel_dielectric(vh, surface.layer.y) - f0) / max(1.0 - f0, 1e-12), 0.0, 1.0);
  vec3 f0t = f0 * surface.tint.rgb;
  return f0t + (1.0 - f0t) * s;
}

float prt_smith_lambda(float c, float a)
{
  c = clamp(c, 1e-6, 1.0);
  float tan2 = (1.0 - c * c) / (c * c);
  return 0.5 * (sqrt(1.0 + a * a * tan2) - 1.0);
}

/* f(l, v) max(0, n . l) of the layer for a light from l (unit irradiance), weighted by
 * 1 - Metallic; comp: the table's (1 - E_ss) / E_ss at mu_o */
vec3 prt_point_specular(vec3 n, vec3 v, vec3 l, float mu_o, float comp)
{
  float mu_i = dot(n, l);
  if (mu_i <= 0.0 || mu_o <= 0.0 || surface.layer.w <= 0.0) {
    return vec3(0.0);
  }
  vec3 h = normalize(v + l);
  float a = surface.layer.x;
  float a2 = a * a;
  float nh = dot(n, h);
  vec3 off = cross(n, h); /* sin^2 of the half vector's angle without cancellation */
  float den = nh * nh * a2 + dot(off, off);
  float d = a2 / (PRT_PI * den * den);
  float g2 = 1.0 / (1.0 + prt_smith_lambda(mu_i, a) + prt_smith_lambda(mu_o, a));
  vec3 f = prt_layer_fresnel(clamp(dot(v, h), 0.0, 1.0));
  return surface.layer.w * d * g2 / (4.0 * mu_o) * f * (1.0 + surface.ms.rgb * comp);
}
