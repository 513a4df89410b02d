// PRT Baker shader snippets (HLSL; Unity / Unreal). Conventions: docs/engines.md.
// Unity: lights are canonical radiance SH in Unity's frame (PrtMath.Canonical of a
// SphericalHarmonicsL2), basis WITH the Condon–Shortley sign; Unreal: SHCommon.ush's basis.

float3 PrtLight[9];   // radiance SH, object frame (rotate on the CPU)

// sh_transfer, order 3 RGB, transfer t[i] = float3(r, g, b) of coefficient i
float3 PrtVertexTransfer(float3 t[9]) {
  float3 o = 0;
  [unroll] for (int i = 0; i < 9; i++) o += PrtLight[i] * t[i];
  return o;                           // exit radiance (linear)
}

// mono layout from Unity UVs: uv1.xy uv2.xy uv3.xy uv4.xy uv5.x = t[0..8], uv5.y uv6.xy = albedo
float3 PrtMonoTransfer(float2 uv1, float2 uv2, float2 uv3, float2 uv4, float2 uv5, float2 uv6) {
  float t[9] = { uv1.x, uv1.y, uv2.x, uv2.y, uv3.x, uv3.y, uv4.x, uv4.y, uv5.x };
  float3 o = 0;
  [unroll] for (int i = 0; i < 9; i++) o += PrtLight[i] * t[i];
  return o * float3(uv5.y, uv6.x, uv6.y);
}

// SH basis with the CS sign (Unity SRP ks / Unreal SHBasisFunction3), bands 0..2
void PrtBasis3CS(float3 d, out float y[9]) {
  y[0] = 0.282095;
  y[1] = -0.488603 * d.y; y[2] = 0.488603 * d.z; y[3] = -0.488603 * d.x;
  y[4] = 1.092548 * d.x * d.y; y[5] = -1.092548 * d.y * d.z; y[6] = 0.315392 * (3 * d.z * d.z - 1);
  y[7] = -1.092548 * d.x * d.z; y[8] = 0.546274 * (d.x * d.x - d.y * d.y);
}

// ldprt, one lobe, order 3 (same packing as the GLSL snippet); Unity: B = cross(N, T.xyz) * T.w
float3 PrtLdprt1(float4 l0, float4 l1, float4 l2, float3 N, float4 T) {
  float3 B = T.w * cross(N, T.xyz);
  float3 s = normalize(l0.w * T.xyz + l1.w * B + l2.w * N);
  float y[9]; PrtBasis3CS(s, y);
  float3 t0 = PrtLight[0] * y[0];
  float3 t1 = PrtLight[1] * y[1] + PrtLight[2] * y[2] + PrtLight[3] * y[3];
  float3 t2 = 0;
  [unroll] for (int i = 4; i < 9; i++) t2 += PrtLight[i] * y[i];
  return l0.xyz * 3.5449077 * t0 + l1.xyz * 2.0466534 * t1 + l2.xyz * 1.5853309 * t2;
}
