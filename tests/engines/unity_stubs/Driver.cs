// Test driver: reads "probes no ni" then the flattened matrices and a SphericalHarmonicsL2 ambient
// probe (27 floats sh[rgb, i], rgb-major), relights with PrtBaker, prints the baked probes.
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
