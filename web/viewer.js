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
  for (const m of prtMeshes) PRT.relightVertexTransfer(m, light);
  renderer.render(scene, camera);
}

const turn = document.getElementById("turn");
turn.value = +params.get("rotate") || 0;
turn.oninput = () => { document.getElementById("deg").textContent = turn.value + "°"; relight(+turn.value); };
turn.oninput();
status(`${prtMeshes.length} PRT mesh(es)`);
document.title = "ready";
