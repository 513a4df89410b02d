// PRT Baker runtime for three.js (ES module; npm "three", runtimes/threejs/package.json).
//
// Relights what `prt-bake … --export DIR --engine threejs` writes (docs/engines.md):
//  - vertex transfer  (_PRT_T{R,G,B}_{k} in the .glb, read by GLTFLoader as _prt_tr_0 …),
//  - LDPRT lobes      (_PRT_LDPRT_{k}_{j} + NORMAL + TANGENT),
//  - probe volumes    (<volume>.three.json: per-probe transfer matrices → SphericalHarmonics3),
// from an SH light given as three.js coefficients (radiance, three.js frame and basis: what
// SphericalHarmonics3.toArray() holds, extended to any order ≤ 8 with the same spelling).
//
// Conventions: real orthonormal SH, index l*l+l+m, basis WITHOUT the Condon–Shortley sign
// (three.js: Y1,-1 = +0.488603 y), directions in three.js's frame (Y up). A light array is
// coefficient-major: light[3*i + c], c = r, g, b.
import { BufferAttribute, SphericalHarmonics3, Vector3 } from "three";

export const EXTENSION = "PRTBAKER_radiance_transfer";
const MAX_ORDER = 8;

function factorial(n) { let r = 1; for (let i = 2; i <= n; i++) r *= i; return r; }

const K = [];
for (let l = 0; l < MAX_ORDER; l++) {
  K.push([]);
  for (let m = 0; m <= l; m++) K[l].push(Math.sqrt((2 * l + 1) / (4 * Math.PI) * factorial(l - m) / factorial(l + m)));
}

/** Real SH without the CS sign (three.js spelling) of bands 0..order-1 at unit (x, y, z). */
export function shBasis(order, x, y, z, out = new Float64Array(order * order)) {
  const cm = [1], sm = [0];
  for (let m = 1; m < order; m++) {
    cm.push(cm[m - 1] * x - sm[m - 1] * y);
    sm.push(cm[m - 1] * y + sm[m - 1] * x);
  }
  for (let m = 0; m < order; m++) {
    let qmm = 1;
    for (let i = 1; i < 2 * m; i += 2) qmm *= i;   // (2m-1)!!, no (-1)^m: no CS sign
    let q2 = 0, q1 = qmm;
    for (let l = m; l < order; l++) {
      let q;
      if (l === m) q = qmm;
      else if (l === m + 1) { q = z * (2 * m + 1) * qmm; q2 = q1; q1 = q; }
      else { q = ((2 * l - 1) * z * q1 - (l + m - 1) * q2) / (l - m); q2 = q1; q1 = q; }
      const k = K[l][m];
      if (m === 0) out[l * l + l] = k * q;
      else {
        out[l * l + l + m] = Math.SQRT2 * k * q * cm[m];
        out[l * l + l - m] = Math.SQRT2 * k * q * sm[m];
      }
    }
  }
  return out;
}

export function orderOf(n2) {
  const o = Math.round(Math.sqrt(n2));
  if (o * o !== n2) throw new Error(`${n2} SH coefficients is not a square number`);
  return o;
}

/** (n² × n², row-major) D with rotate(c, R) = D c: coefficients of f(R⁻¹ ω) (R row-major 3×3).
 *  Exact least squares on 2n²+8 fixed directions (the basis is band-limited). */
export function rotationMatrix(order, R) {
  const n2 = order * order, N = 2 * n2 + 8;
  const A = new Float64Array(N * n2), B = new Float64Array(N * n2);
  for (let k = 0; k < N; k++) {
    const zz = 1 - (2 * k + 1) / N, r = Math.sqrt(1 - zz * zz), ph = k * Math.PI * (3 - Math.sqrt(5));
    const x = r * Math.cos(ph), y = r * Math.sin(ph);
    shBasis(order, x, y, zz, A.subarray(k * n2, (k + 1) * n2));
    shBasis(order, R[0] * x + R[1] * y + R[2] * zz, R[3] * x + R[4] * y + R[5] * zz, R[6] * x + R[7] * y + R[8] * zz,
      B.subarray(k * n2, (k + 1) * n2));
  }
  // normal equations (AᵀA) X = AᵀB, X = Dᵀ
  const M = new Float64Array(n2 * n2), Y = new Float64Array(n2 * n2);
  for (let i = 0; i < n2; i++) for (let j = 0; j < n2; j++) {
    let s = 0, t = 0;
    for (let k = 0; k < N; k++) { s += A[k * n2 + i] * A[k * n2 + j]; t += A[k * n2 + i] * B[k * n2 + j]; }
    M[i * n2 + j] = s; Y[i * n2 + j] = t;
  }
  for (let c = 0; c < n2; c++) {               // Gauss–Jordan (M is symmetric positive definite)
    const p = M[c * n2 + c];
    for (let j = 0; j < n2; j++) { M[c * n2 + j] /= p; Y[c * n2 + j] /= p; }
    for (let r = 0; r < n2; r++) {
      if (r === c) continue;
      const f = M[r * n2 + c];
      if (f === 0) continue;
      for (let j = 0; j < n2; j++) { M[r * n2 + j] -= f * M[c * n2 + j]; Y[r * n2 + j] -= f * Y[c * n2 + j]; }
    }
  }
  const D = new Float64Array(n2 * n2);          // D = Xᵀ, entries below 1e-12 are rounding
  for (let i = 0; i < n2; i++) for (let j = 0; j < n2; j++) {
    const v = Y[j * n2 + i];
    D[i * n2 + j] = Math.abs(v) < 1e-12 ? 0 : v;
  }
  return D;
}

/** Light (coefficient-major n²×3) turned by R: rotate(L, R). */
export function rotateLight(light, R) {
  const n2 = light.length / 3, order = orderOf(n2), D = rotationMatrix(order, R);
  const out = new Float64Array(light.length);
  for (let i = 0; i < n2; i++) for (let j = 0; j < n2; j++) {
    const d = D[i * n2 + j];
    if (d === 0) continue;
    for (let c = 0; c < 3; c++) out[3 * i + c] += d * light[3 * j + c];
  }
  return out;
}

/** The light (world, three.js frame) in an object's local frame: rotate(L, R_objᵀ). */
export function lightInObject(light, object) {
  object.updateWorldMatrix(true, false);
  const e = object.matrixWorld.elements;          // column-major 4×4
  const c0 = new Vector3(e[0], e[1], e[2]).normalize(), c1 = new Vector3(e[4], e[5], e[6]).normalize();
  const c2 = new Vector3(e[8], e[9], e[10]).normalize();
  // R row-major with columns c0 c1 c2; Rᵀ row-major has rows c0 c1 c2
  const Rt = [c0.x, c0.y, c0.z, c1.x, c1.y, c1.z, c2.x, c2.y, c2.z];
  const det = c0.dot(new Vector3().crossVectors(c1, c2));
  if (det < 0) {                                  // a mirror: (-I)(-R); band l gets (-1)^l
    const out = rotateLight(light, Rt.map((v) => -v));
    const n2 = light.length / 3;
    for (let l = 0; l * l < n2; l++) if (l % 2) for (let i = l * l; i < (l + 1) * (l + 1); i++) for (let c = 0; c < 3; c++) out[3 * i + c] = -out[3 * i + c];
    return out;
  }
  return rotateLight(light, Rt);
}

function pad(light, n2) {
  const out = new Float64Array(n2 * 3);
  out.set(light.length >= n2 * 3 ? light.subarray(0, n2 * 3) : light);
  return out;
}

function primExt(mesh) {
  return (mesh.userData && mesh.userData.gltfExtensions && mesh.userData.gltfExtensions[EXTENSION]) || null;
}

/** Transfer order of a mesh: from the extension, else from the attribute count. */
export function transferOrder(mesh) {
  const ext = primExt(mesh);
  if (ext && ext.order) return ext.order;
  let k = 0;
  while (mesh.geometry.getAttribute(`_prt_tr_${k}`)) k++;
  if (!k) return 0;
  return Math.floor(Math.sqrt(4 * k));
}

/** Exit radiance per vertex of a vertex-transfer mesh under a world light: written into a
 *  linear RGB "color" attribute (show it with vertexColors and no other lighting). */
export function relightVertexTransfer(mesh, worldLight, { scale = 1.0 } = {}) {
  const g = mesh.geometry, order = transferOrder(mesh), n2 = order * order;
  if (!order) throw new Error(`${mesh.name}: no _PRT_T* transfer attributes`);
  const L = pad(lightInObject(worldLight, mesh), n2);
  const k = Math.ceil(n2 / 4), V = g.getAttribute("position").count;
  const out = new Float32Array(V * 3);
  ["r", "g", "b"].forEach((ch, c) => {
    for (let a = 0; a < k; a++) {
      const attr = g.getAttribute(`_prt_t${ch}_${a}`);
      if (!attr) throw new Error(`${mesh.name}: attribute _PRT_T${ch.toUpperCase()}_${a} is missing`);
      const arr = attr.array, st = attr.itemSize;
      for (let v = 0; v < V; v++) {
        let s = 0;
        for (let j = 0; j < 4 && 4 * a + j < n2; j++) s += arr[v * st + j] * L[3 * (4 * a + j) + c];
        out[v * 3 + c] += s;
      }
    }
  });
  for (let i = 0; i < out.length; i++) out[i] *= scale;
  setColors(g, out);
  return out;
}

/** LDPRT: Σ_k Σ_l zh[k,l,c] · sqrt(4π/(2l+1)) Σ_m L_lm Y_lm(axis_k), axis from the tangent frame. */
export function relightLDPRT(mesh, worldLight, { order, lobes, scale = 1.0 } = {}) {
  const g = mesh.geometry, ext = primExt(mesh);
  const ld = (ext && ext.ldprt) || {};
  order = order || ld.order; lobes = lobes || ld.lobes;
  if (!order || !lobes) throw new Error(`${mesh.name}: LDPRT order/lobes unknown (no ${EXTENSION} extension)`);
  const L = pad(lightInObject(worldLight, mesh), order * order);
  const N = g.getAttribute("normal"), T = g.getAttribute("tangent");
  if (!N || !T) throw new Error(`${mesh.name}: LDPRT needs NORMAL and TANGENT`);
  const J = Math.max(order, 3), V = N.count, out = new Float32Array(V * 3), Y = new Float64Array(order * order);
  const cl = []; for (let l = 0; l < order; l++) cl.push(Math.sqrt(4 * Math.PI / (2 * l + 1)));
  const attrs = [];
  for (let k = 0; k < lobes; k++) { attrs.push([]); for (let j = 0; j < J; j++) attrs[k].push(g.getAttribute(`_prt_ldprt_${k}_${j}`)); }
  for (let v = 0; v < V; v++) {
    const nx = N.getX(v), ny = N.getY(v), nz = N.getZ(v);
    const tx = T.getX(v), ty = T.getY(v), tz = T.getZ(v), w = T.getW(v);
    const bx = w * (ny * tz - nz * ty), by = w * (nz * tx - nx * tz), bz = w * (nx * ty - ny * tx);
    for (let k = 0; k < lobes; k++) {
      const a0 = attrs[k][0].getW(v), a1 = attrs[k][1].getW(v), a2 = attrs[k][2].getW(v);
      let sx = a0 * tx + a1 * bx + a2 * nx, sy = a0 * ty + a1 * by + a2 * ny, sz = a0 * tz + a1 * bz + a2 * nz;
      const len = Math.hypot(sx, sy, sz) || 1; sx /= len; sy /= len; sz /= len;
      shBasis(order, sx, sy, sz, Y);
      for (let l = 0; l < order; l++) {
        const at = attrs[k][l];
        const zr = at.getX(v), zg = at.getY(v), zb = at.getZ(v);
        for (let c = 0; c < 3; c++) {
          let t = 0;
          for (let i = l * l; i < (l + 1) * (l + 1); i++) t += L[3 * i + c] * Y[i];
          out[v * 3 + c] += [zr, zg, zb][c] * cl[l] * t;
        }
      }
    }
  }
  for (let i = 0; i < out.length; i++) out[i] *= scale;
  setColors(g, out);
  return out;
}

function setColors(g, rgb) {
  const attr = g.getAttribute("color");
  if (attr && attr.array.length === rgb.length && attr.itemSize === 3) { attr.array.set(rgb); attr.needsUpdate = true; }
  else g.setAttribute("color", new BufferAttribute(rgb, 3));
}

/** Probe radiance SH (P × n_out² × 3, flat) of a <volume>.three.json under a world light. */
export function relightVolume(doc, worldLight) {
  const no = doc.order * doc.order, ni = doc.order_in * doc.order_in, P = doc.positions.length;
  const L = pad(worldLight, ni), out = new Float64Array(P * no * 3);
  for (let p = 0; p < P; p++) {
    const M = doc.matrices[p];
    for (let a = 0; a < no; a++) for (let b = 0; b < ni; b++) for (let c = 0; c < 3; c++) out[(p * no + a) * 3 + c] += M[a][b][c] * L[3 * b + c];
  }
  return out;
}

/** One probe's radiance as a SphericalHarmonics3 (bands 0..2; LightProbe-ready). */
export function probeSH3(doc, radiance, p) {
  const no = doc.order * doc.order, sh = new SphericalHarmonics3();
  for (let i = 0; i < Math.min(9, no); i++) {
    sh.coefficients[i].set(radiance[(p * no + i) * 3], radiance[(p * no + i) * 3 + 1], radiance[(p * no + i) * 3 + 2]);
  }
  return sh;
}

/** Trilinear lookup at a three.js position (grid of the Blender bake, see doc.index). */
export function sampleVolume(doc, radiance, position) {
  const Tb = doc.to_blender, s = 1 / doc.unit_scale;
  const b = [0, 1, 2].map((r) => (Tb[r][0] * position.x + Tb[r][1] * position.y + Tb[r][2] * position.z) * s);
  const [nx, ny, nz] = doc.resolution, no = doc.order * doc.order;
  const P0 = doc.positions[0], P1 = doc.positions[doc.positions.length - 1];
  const lo = [0, 1, 2].map((r) => (Tb[r][0] * P0[0] + Tb[r][1] * P0[1] + Tb[r][2] * P0[2]) * s);
  const hi = [0, 1, 2].map((r) => (Tb[r][0] * P1[0] + Tb[r][1] * P1[1] + Tb[r][2] * P1[2]) * s);
  const res = [nx, ny, nz], g = [0, 1, 2].map((r) => {
    const t = res[r] > 1 ? (b[r] - lo[r]) / (hi[r] - lo[r]) * (res[r] - 1) : 0;
    return Math.min(Math.max(t, 0), res[r] - 1);
  });
  const i0 = g.map((t, r) => Math.min(Math.floor(t), Math.max(res[r] - 2, 0))), f = g.map((t, r) => t - i0[r]);
  const sh = new SphericalHarmonics3();
  for (let dx = 0; dx < 2; dx++) for (let dy = 0; dy < 2; dy++) for (let dz = 0; dz < 2; dz++) {
    const w = (dx ? f[0] : 1 - f[0]) * (dy ? f[1] : 1 - f[1]) * (dz ? f[2] : 1 - f[2]);
    const ix = Math.min(i0[0] + dx, nx - 1), iy = Math.min(i0[1] + dy, ny - 1), iz = Math.min(i0[2] + dz, nz - 1);
    const p = (ix * ny + iy) * nz + iz;
    for (let i = 0; i < Math.min(9, no); i++) sh.coefficients[i].add(new Vector3(radiance[(p * no + i) * 3],
      radiance[(p * no + i) * 3 + 1], radiance[(p * no + i) * 3 + 2]).multiplyScalar(w));
  }
  return sh;
}

/** Environment turned by `degrees` about three.js's +Y (= Blender's +Z, the viewer's slider). */
export function rotateLightY(light, degrees) {
  const a = degrees * Math.PI / 180, c = Math.cos(a), s = Math.sin(a);
  return rotateLight(light, [c, 0, s, 0, 1, 0, -s, 0, c]);
}

/** The export's world light (extension root "lighting") as a flat coefficient-major array. */
export function exportLight(gltfJson) {
  const ext = gltfJson.extensions && gltfJson.extensions[EXTENSION];
  if (!ext || !ext.lighting) throw new Error(`no ${EXTENSION}.lighting in the glTF`);
  return Float64Array.from(ext.lighting.coefficients.flat());
}
