// Test driver: reads "probes no ni" then the flattened matrices and a SphericalHarmonicsL2 ambient
// probe (27 floats sh[rgb, i], rgb-major), relights with PrtBaker, prints the baked probes;
// with a second argument "vertices": vertex transfer instead, prints the vertex colours.
using System;
using System.Globalization;
using System.IO;
using UnityEngine.Rendering;

static class Driver
{
    static void Main(string[] args)
    {
        var tok = File.ReadAllText(args[0]).Split((char[])null, StringSplitOptions.RemoveEmptyEntries);
        int k = 0;
        Func<float> next = () => float.Parse(tok[k++], CultureInfo.InvariantCulture);
        if (args.Length > 1 && args[1] == "vertices")
        {
            // "V n2" then transfer[(v * n2 + i) * 3 + c], then the SphericalHarmonicsL2 ambient probe
            int V = (int)next(), n2 = (int)next();
            var t = new float[V * n2 * 3];
            for (int i = 0; i < t.Length; i++) t[i] = next();
            var a = new SphericalHarmonicsL2();
            for (int c = 0; c < 3; c++) for (int i = 0; i < 9; i++) a[c, i] = next();
            var cols = PrtBaker.PrtMath.RelightVertices(t, V, n2, PrtBaker.PrtMath.Canonical(a));
            var sb = new System.Text.StringBuilder();
            foreach (var col in cols)
                sb.Append(col.r.ToString("R", CultureInfo.InvariantCulture)).Append(' ')
                  .Append(col.g.ToString("R", CultureInfo.InvariantCulture)).Append(' ')
                  .Append(col.b.ToString("R", CultureInfo.InvariantCulture)).Append(' ');
            Console.Out.WriteLine(sb.ToString());
            return;
        }
        int probes = (int)next(), no = (int)next(), ni = (int)next();
        var m = new float[probes * no * ni * 3];
        for (int i = 0; i < m.Length; i++) m[i] = next();
        var amb = new SphericalHarmonicsL2();
        for (int c = 0; c < 3; c++) for (int i = 0; i < 9; i++) amb[c, i] = next();
        UnityEngine.RenderSettings.ambientProbe = amb;
        var vol = new PrtBaker.PrtBakerVolume { matrices = m, probeCount = probes, orderOut = (int)Math.Round(Math.Sqrt(no)),
                                               orderIn = (int)Math.Round(Math.Sqrt(ni)) };
        vol.Apply();
        var w = Console.Out;
        foreach (var sh in UnityEngine.LightmapSettings.lightProbes.bakedProbes)
            for (int c = 0; c < 3; c++) for (int i = 0; i < 9; i++) w.Write(sh[c, i].ToString("R", CultureInfo.InvariantCulture) + " ");
        w.WriteLine();
    }
}
