// PRT Baker runtime for Unity (C#). Relights what `prt-bake … --export DIR --engine unity` writes
// (docs/engines.md): probe-volume transfer matrices into LightProbes.bakedProbes, and vertex
// transfer into mesh colours, from the scene's own ambient probe (RenderSettings.ambientProbe)
// or any SphericalHarmonicsL2.
//
// Conventions (checked in tests/engines/test_unity_runtime.py, compiled with Mono's mcs against
// stubs of the Unity types):
//  - SphericalHarmonicsL2 sh[rgb, i] holds Unity's premultiplied layout: sh = (A_l / pi) * ks_i *
//    L_i with ks = {k0, -k1, k1, -k1, k2, -k2, k3, -k2, k4} (SRP SphericalHarmonicMath) and
//    A_l / pi = 1, 2/3, 1/4; "canonical" L is CS-signed radiance SH in Unity's frame.
//  - The exported matrices and transfer are in Unity's frame and that canonical basis:
//    probe radiance R[a, c] = sum_b M[p, a, b, c] * L[b, c]; vertex exit radiance = sum_i L[i, c] * T[v, i, c].
using UnityEngine;
using UnityEngine.Rendering;

namespace PrtBaker
{
    public static class PrtMath
    {
        const float k0 = 0.28209479177387814347f, k1 = 0.48860251190291992159f, k2 = 1.09254843059207907054f;
        const float k3 = 0.31539156525252000603f, k4 = 0.54627421529603953527f;
        static readonly float[] Ks = { k0, -k1, k1, -k1, k2, -k2, k3, -k2, k4 };
        static readonly float[] CosOverPi = { 1f, 2f / 3f, 2f / 3f, 2f / 3f, 0.25f, 0.25f, 0.25f, 0.25f, 0.25f };

        /// <summary>Unity's SphericalHarmonicsL2 → canonical radiance light[i * 3 + c] (9 x rgb).</summary>
        public static float[] Canonical(SphericalHarmonicsL2 sh)
        {
            var light = new float[27];
            for (int i = 0; i < 9; i++)
                for (int c = 0; c < 3; c++)
                    light[i * 3 + c] = sh[c, i] / (CosOverPi[i] * Ks[i]);
            return light;
        }

        /// <summary>Canonical radiance (first 9 coefficients of radiance[offset + i * 3 + c]) → SphericalHarmonicsL2.</summary>
        public static SphericalHarmonicsL2 ToUnity(float[] radiance, int offset, int n2)
        {
            var sh = new SphericalHarmonicsL2();
            for (int i = 0; i < 9; i++)
                for (int c = 0; c < 3; c++)
                    sh[c, i] = i < n2 ? radiance[offset + i * 3 + c] * CosOverPi[i] * Ks[i] : 0f;
            return sh;
        }

        /// <summary>Probe radiance SH under a canonical light: matrices[((p * no + a) * ni + b) * 3 + c].</summary>
        public static SphericalHarmonicsL2[] RelightProbes(float[] matrices, int probes, int no, int ni, float[] light)
        {
            var outp = new SphericalHarmonicsL2[probes];
            var r = new float[no * 3];
            int nl = light.Length / 3;
            for (int p = 0; p < probes; p++)
            {
                for (int a = 0; a < no; a++)
                    for (int c = 0; c < 3; c++)
                    {
                        double s = 0;
                        for (int b = 0; b < ni && b < nl; b++)
                            s += (double)matrices[((p * no + a) * ni + b) * 3 + c] * light[b * 3 + c];
                        r[a * 3 + c] = (float)s;
                    }
                outp[p] = ToUnity(r, 0, no);
            }
            return outp;
        }

        /// <summary>Vertex exit radiance (linear RGB) of transfer[(v * n2 + i) * 3 + c] under a canonical light.</summary>
        public static Color[] RelightVertices(float[] transfer, int vertices, int n2, float[] light)
        {
            var colors = new Color[vertices];
            int nl = light.Length / 3;
            for (int v = 0; v < vertices; v++)
            {
                double r = 0, g = 0, b = 0;
                for (int i = 0; i < n2 && i < nl; i++)
                {
                    int t = (v * n2 + i) * 3;
                    r += (double)transfer[t] * light[i * 3];
                    g += (double)transfer[t + 1] * light[i * 3 + 1];
                    b += (double)transfer[t + 2] * light[i * 3 + 2];
                }
                colors[v] = new Color((float)r, (float)g, (float)b, 1f);
            }
            return colors;
        }
    }

    /// <summary>Relights a PRT Baker probe volume into the scene's light probes each time the
    /// ambient probe changes (assign the arrays from the exported .unity.json).</summary>
    public class PrtBakerVolume : MonoBehaviour
    {
        public float[] matrices;     // "matrices" of <volume>.unity.json, flattened
        public int probeCount, orderOut = 3, orderIn = 3;

        public SphericalHarmonicsL2[] Relight(SphericalHarmonicsL2 ambient)
        {
            return PrtMath.RelightProbes(matrices, probeCount, orderOut * orderOut, orderIn * orderIn,
                                         PrtMath.Canonical(ambient));
        }

        public void Apply()
        {
            // the probe positions were placed from "positions" (LightmapSettings.lightProbes) in the same order
            LightmapSettings.lightProbes.bakedProbes = Relight(RenderSettings.ambientProbe);
        }
    }
}
