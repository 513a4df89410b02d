// The viewer page's logic: load the export folder's .glb (listed by the server at /data/index.json),
// show each PRT mesh with its relit vertex colours (linear radiance → sRGB by the renderer), from the
// scene camera stored in the PRTBAKER_radiance_transfer extension, and turn the environment.
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import * as PRT from "prt";

const params = new URLSearchParams(location.search);
const shot = params.has("shot");
if (shot) document.body.classList.add("shot");
const width = +params.get("width") || innerWidth, height = +params.get("height") || innerHeight;
const status = (t) => { document.getElementById("status").textContent = t; };

const renderer = new THREE.WebGLRenderer({ alpha: true, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
renderer.setSize(width, height);
renderer.setClearColor(0x000000, 0);
renderer.outputColorSpace = THREE.SRGBColorSpace;
document.body.appendChild(renderer.domElement);

const index = await (await fetch("/data/index.json")).json();
const glbName = params.get("glb") || index.glb[0];
const gltf = await new GLTFLoader().loadAsync("/data/" + encodeURIComponent(glbName));
const ext = gltf.parser.json.extensions[PRT.EXTENSION];
const scene = gltf.scene;
const prtMeshes = [];
scene.traverse((o) => {
  if (o.isMesh && o.geometry.getAttribute("_prt_tr_0")) {
    o.material = new THREE.MeshBasicMaterial({ vertexColors: true });
    prtMeshes.push(o);
  }
});
const base = PRT.exportLight(gltf.parser.json);

// ?gpu: relight in a vertex shader built from runtimes/shaders/prt.glsl (order-3 RGB transfer)
const gpu = params.has("gpu");
if (gpu) {
  const snippet = await (await fetch("/shaders/prt.glsl")).text();
  const names = [];
  for (const ch of ["r", "g", "b"]) for (let k = 0; k < 3; k++) names.push(`_prt_t${ch}_${k}`);
  for (const m of prtMeshes) {
    if (PRT.transferOrder(m) !== 3) throw new Error(`${m.name}: the GPU path takes order-3 transfer`);
    m.material = new THREE.ShaderMaterial({
      uniforms: { prtLight: { value: Array.from({ length: 9 }, () => new THREE.Vector3()) } },
      // three.js compiles ShaderMaterial as GLSL ES 3.00 on WebGL2 (attribute/varying mapped)
      vertexShader: names.map((n) => `attribute vec4 ${n};`).join("\n") + "\nvarying vec3 vRadiance;\n" + snippet +
        `\nvoid main() { vRadiance = prtVertexTransfer(${names.join(", ")});\n` +
        "  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0); }",
      fragmentShader: "varying vec3 vRadiance;\nvoid main() { gl_FragColor = vec4(vRadiance, 1.0);\n#include <colorspace_fragment>\n}",
    });
  }
}

let camera;
const c = ext.camera;
if (c && c.type === "orthographic") {
  const h = c.height / 2, w = h * (width / height);
  camera = new THREE.OrthographicCamera(-w, w, h, -h, c.near, c.far);
} else if (c) {
  camera = new THREE.PerspectiveCamera(THREE.MathUtils.radToDeg(c.yfov), width / height, c.near, c.far);
} else {
  camera = new THREE.PerspectiveCamera(50, width / height, 0.01, 1000);
  const box = new THREE.Box3().setFromObject(scene), ctr = box.getCenter(new THREE.Vector3());
  camera.position.copy(ctr).add(new THREE.Vector3(0, 0, box.getSize(new THREE.Vector3()).length()));
  camera.lookAt(ctr);
}
if (c) {
  camera.matrixAutoUpdate = false;
  camera.matrix.fromArray(c.matrix);
  camera.matrixWorldNeedsUpdate = true;
  camera.updateMatrixWorld(true);
}

function relight(deg) {
  const light = PRT.rotateLightY(base, deg);
  for (const m of prtMeshes) {
    if (gpu) {
      const L = PRT.lightInObject(light, m);
      m.material.uniforms.prtLight.value.forEach((v, i) => v.set(L[3 * i], L[3 * i + 1], L[3 * i + 2]));
    } else {
      PRT.relightVertexTransfer(m, light);
    }
  }
  renderer.render(scene, camera);
}

const turn = document.getElementById("turn");
turn.value = +params.get("rotate") || 0;
turn.oninput = () => { document.getElementById("deg").textContent = turn.value + "°"; relight(+turn.value); };
turn.oninput();
status(`${prtMeshes.length} PRT mesh(es)`);
document.title = "ready";
