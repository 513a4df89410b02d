// Minimal stand-ins for the Unity types runtimes/unity/PrtBaker.cs uses, so Mono's C# compiler
// can build and run it here. SphericalHarmonicsL2 keeps Unity's indexer [rgb, coefficient].
namespace UnityEngine.Rendering
{
    public struct SphericalHarmonicsL2
    {
        float[] v;
        public float this[int rgb, int coefficient]
        {
            get { return v == null ? 0f : v[rgb * 9 + coefficient]; }
            set { if (v == null) v = new float[27]; v[rgb * 9 + coefficient] = value; }
        }
    }
}

namespace UnityEngine
{
    public struct Color
    {
        public float r, g, b, a;
        public Color(float r, float g, float b, float a) { this.r = r; this.g = g; this.b = b; this.a = a; }
    }
    public class MonoBehaviour { }
    public class LightProbes { public Rendering.SphericalHarmonicsL2[] bakedProbes; }
    public static class LightmapSettings { public static LightProbes lightProbes = new LightProbes(); }
    public static class RenderSettings { public static Rendering.SphericalHarmonicsL2 ambientProbe; }
}
