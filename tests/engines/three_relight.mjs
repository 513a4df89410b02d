// Load an exported .glb with three.js's own GLTFLoader and relight it with runtimes/threejs/prt.js.
// stdin: {"glb": path, "light": [n²·3 floats, three.js world frame], "ldprt": bool,
//         "volume": path of <volume>.three.json or null, "at": [[x, y, z], ...] (three.js frame)}
// stdout: {"meshes": {name: {"radiance": [...], "vertex": [...], "ldprt": [...]}}, "probes": [[27]...]}
import fs from "node:fs";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import * as PRT from "./prt.js";

const input = JSON.parse(fs.readFileSync(0, "utf8"));
const buf = fs.readFileSync(input.glb);
const ab = buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength);
const gltf = await new Promise((res, rej) => new GLTFLoader().parse(ab, "", res, rej));
const light = Float64Array.from(input.light);
const out = { meshes: {}, probes: [], exportLight: Array.from(PRT.exportLight(gltf.parser.json)) };
gltf.scene.updateMatrixWorld(true);
gltf.scene.traverse((o) => {
  if (!o.isMesh || !o.geometry.getAttribute("_prt_tr_0")) return;
  const name = o.name;
  const e = { radiance: Array.from(PRT.relightVertexTransfer(o, light)),
              vertex: Array.from(o.geometry.getAttribute("_prt_vertex").array) };
  if (input.ldprt) e.ldprt = Array.from(PRT.relightLDPRT(o, light));
  out.meshes[name] = e;
});
if (input.volume) {
  const doc = JSON.parse(fs.readFileSync(input.volume, "utf8"));
  const rad = PRT.relightVolume(doc, light);
  for (let p = 0; p < doc.positions.length; p++) out.probes.push(PRT.probeSH3(doc, rad, p).toArray());
  out.lookup = input.at.map((a) => PRT.sampleVolume(doc, rad, { x: a[0], y: a[1], z: a[2] }).toArray());
}
process.stdout.write(JSON.stringify(out));
