// PRT Baker shader snippets (GLSL; three.js ShaderMaterial / Godot shading language spell the same).
// Conventions: docs/engines.md. Lights are radiance SH in the ENGINE's frame and basis (the export's
// --engine), rotated into the object's local frame on the CPU (runtimes/threejs/prt.js lightInObject).

// -- sh_transfer (order 3, RGB): attributes _prt_t{r,g,b}_{0..2} (VEC4, 9 used + 3 zero)
uniform vec3 prtLight[9];            // radiance SH, object frame
vec3 prtVertexTransfer(vec4 r0, vec4 r1, vec4 r2, vec4 g0, vec4 g1, vec4 g2, vec4 b0, vec4 b1, vec4 b2) {
  vec3 o = vec3(0.0);
  float tr[9] = float[9](r0.x, r0.y, r0.z, r0.w, r1.x, r1.y, r1.z, r1.w, r2.x);
  float tg[9] = float[9](g0.x, g0.y, g0.z, g0.w, g1.x, g1.y, g1.z, g1.w, g2.x);
  float tb[9] = float[9](b0.x, b0.y, b0.z, b0.w, b1.x, b1.y, b1.z, b1.w, b2.x);
  for (int i = 0; i < 9; i++) o += prtLight[i] * vec3(tr[i], tg[i], tb[i]);
  return o;                           // exit radiance (linear)
}

// -- mono layout: 9 mono coefficients + albedo (Godot CUSTOM0..2 / Unity UVs)
vec3 prtMonoTransfer(float t[9], vec3 albedo) {
  vec3 o = vec3(0.0);
  for (int i = 0; i < 9; i++) o += prtLight[i] * t[i];
  return o * albedo;
}

// -- SH basis without the CS sign (three.js / Godot spelling), bands 0..2
void prtBasis3(vec3 d, out float y[9]) {
  y[0] = 0.282095;
  y[1] = 0.488603 * d.y; y[2] = 0.488603 * d.z; y[3] = 0.488603 * d.x;
  y[4] = 1.092548 * d.x * d.y; y[5] = 1.092548 * d.y * d.z; y[6] = 0.315392 * (3.0 * d.z * d.z - 1.0);
  y[7] = 1.092548 * d.x * d.z; y[8] = 0.546274 * (d.x * d.x - d.y * d.y);
}

// -- ldprt (one lobe, order 3): _prt_ldprt_0_{0,1,2}: xyz = RGB zh of band j, w = axis component j
vec3 prtLdprt1(vec4 l0, vec4 l1, vec4 l2, vec3 N, vec4 T) {
  vec3 B = T.w * cross(N, T.xyz);
  vec3 s = normalize(l0.w * T.xyz + l1.w * B + l2.w * N);
  float y[9]; prtBasis3(s, y);
  vec3 t0 = prtLight[0] * y[0];
  vec3 t1 = prtLight[1] * y[1] + prtLight[2] * y[2] + prtLight[3] * y[3];
  vec3 t2 = vec3(0.0);
  for (int i = 4; i < 9; i++) t2 += prtLight[i] * y[i];
  // T_l(s) = sqrt(4 pi / (2l+1)) * sum_m L_lm Y_lm(s)
  return l0.xyz * 3.5449077 * t0 + l1.xyz * 2.0466534 * t1 + l2.xyz * 1.5853309 * t2;
}

// -- probes: a SphericalHarmonics3-style probe (radiance, no CS sign) → diffuse irradiance / pi
vec3 prtProbeIrradianceOverPi(vec3 sh[9], vec3 n) {
  return (0.886227 * sh[0] + 1.023328 * (sh[1] * n.y + sh[2] * n.z + sh[3] * n.x)
        + 0.858086 * (sh[4] * n.x * n.y + sh[5] * n.y * n.z + sh[7] * n.x * n.z)
        + sh[6] * (0.743125 * n.z * n.z - 0.247708) + 0.429043 * sh[8] * (n.x * n.x - n.y * n.y)) / 3.14159265;
}
