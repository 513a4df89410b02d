// three.js itself evaluates SH the exporter wrote: SphericalHarmonics3.fromArray(arr).getAt(dir)
// and .getIrradianceAt(dir), and a LightProbe built from the same array.
// stdin: {"sh": [[27 floats], ...], "dirs": [[x, y, z], ...]} (three.js frame)
// stdout: {"radiance": [[[r,g,b] per dir] per sh], "irradiance": [...], "probe": [...]}
import { SphericalHarmonics3, Vector3, LightProbe } from "three";
import fs from "node:fs";

const input = JSON.parse(fs.readFileSync(0, "utf8"));
const out = { radiance: [], irradiance: [], probe: [], roundtrip: [] };
for (const arr of input.sh) {
  const sh = new SphericalHarmonics3().fromArray(arr);
  const probe = new LightProbe(sh, 1.0);
  const rad = [], irr = [], pro = [];
  for (const d of input.dirs) {
    const n = new Vector3(d[0], d[1], d[2]);
    const t = new Vector3();
    sh.getAt(n, t); rad.push([t.x, t.y, t.z]);
    sh.getIrradianceAt(n, t); irr.push([t.x, t.y, t.z]);
    probe.sh.getIrradianceAt(n, t); pro.push([t.x * probe.intensity, t.y * probe.intensity, t.z * probe.intensity]);
  }
  out.radiance.push(rad); out.irradiance.push(irr); out.probe.push(pro);
  out.roundtrip.push(sh.toArray());
}
process.stdout.write(JSON.stringify(out));
