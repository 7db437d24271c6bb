// Rigid transforms as 4x4 row-major nested arrays (as the API sends them), pinhole projection,
// the camera's lens (OpenCV's k1 k2 p1 p2 k3, `/api/camera` distortion) and the binary PLY
// clouds of the scans.

export function invertRigid(T) {
  const R = [0, 1, 2].map((i) => [T[0][i], T[1][i], T[2][i]]); // R^T
  const t = [0, 1, 2].map((i) => -(R[i][0] * T[0][3] + R[i][1] * T[1][3] + R[i][2] * T[2][3]));
  return [[...R[0], t[0]], [...R[1], t[1]], [...R[2], t[2]], [0, 0, 0, 1]];
}

export function multiply(A, B) {
  return A.map((row) => [0, 1, 2, 3].map((j) => row.reduce((s, a, k) => s + a * B[k][j], 0)));
}

export function rotZ(yaw) {
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  return [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]];
}

/**
 * The vehicle pose (x, y, z [m]; REP 103 roll, pitch, yaw [rad], roll and pitch 0 when not
 * given) as T_world_vehicle: R = Rz(yaw) Ry(pitch) Rx(roll), as the console's `Pose`.
 */
export function vehicleTransform(v) {
  const roll = v.roll ?? 0;
  const pitch = v.pitch ?? 0;
  let T = rotZ(v.yaw);
  if (roll !== 0 || pitch !== 0) {
    const cr = Math.cos(roll);
    const sr = Math.sin(roll);
    const cp = Math.cos(pitch);
    const sp = Math.sin(pitch);
    const tilt = [[cp, sp * sr, sp * cr, 0], [0, cr, -sr, 0], [-sp, cp * sr, cp * cr, 0], [0, 0, 0, 1]];
    T = multiply(T, tilt);
  }
  T[0][3] = v.x;
  T[1][3] = v.y;
  T[2][3] = v.z;
  return T;
}

export function quatToMatrix([w, x, y, z]) {
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

/**
 * A projector for world points into a camera: K (fx, fy, cx, cy) and T_world_camera.
 * Returns [u, v] in pixels (OpenCV: pixel centres at integers) or null behind the camera.
 */
export function projector(cam, T_world_camera) {
  const M = invertRigid(T_world_camera);
  const { fx, fy, cx, cy } = cam;
  return (p) => {
    const x = M[0][0] * p[0] + M[0][1] * p[1] + M[0][2] * p[2] + M[0][3];
    const y = M[1][0] * p[0] + M[1][1] * p[1] + M[1][2] * p[2] + M[1][3];
    const z = M[2][0] * p[0] + M[2][1] * p[1] + M[2][2] * p[2] + M[2][3];
    if (z <= 1e-6) return null;
    return [fx * (x / z) + cx, fy * (y / z) + cy];
  };
}

/** The camera has a lens: some of its distortion coefficients are not 0. */
export function hasLens(cam) {
  return Array.isArray(cam?.distortion) && cam.distortion.some((k) => k !== 0);
}

/**
 * Where the camera's raw image shows the pinhole pixel [u, v] of its K: OpenCV's model
 * (cv2.projectPoints with k1 k2 p1 p2 k3). The scan's view and every pixel of the API are
 * pinhole pixels; the live stream is raw, so its overlays go through this.
 */
export function distortPixel(cam, [u, v]) {
  const { fx, fy, cx, cy } = cam;
  const [k1, k2, p1, p2, k3] = cam.distortion;
  const x = (u - cx) / fx;
  const y = (v - cy) / fy;
  const r2 = x * x + y * y;
  const radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
  return [
    fx * (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)) + cx,
    fy * (y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y) + cy,
  ];
}

const UNDISTORT_ITERATIONS = 40; // fixed-point steps at most (OpenCV's default is 5)
const UNDISTORT_TOL_PX = 1e-6; // stop once the pixel goes back through the lens this close

/**
 * The pinhole pixel of K that the camera's raw image shows at [u, v]: `distortPixel`
 * inverted by OpenCV's fixed-point iteration (cv2.undistortPoints with P = K), run until
 * the result maps back through the lens within 1e-6 px.
 */
export function undistortPixel(cam, [u, v]) {
  if (!hasLens(cam)) return [u, v];
  const { fx, fy, cx, cy } = cam;
  const [k1, k2, p1, p2, k3] = cam.distortion;
  const x0 = (u - cx) / fx;
  const y0 = (v - cy) / fy;
  let x = x0;
  let y = y0;
  for (let i = 0; i < UNDISTORT_ITERATIONS; i += 1) {
    const r2 = x * x + y * y;
    const icdist = 1 / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)));
    const dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    const dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
    x = (x0 - dx) * icdist;
    y = (y0 - dy) * icdist;
    const [du, dv] = distortPixel(cam, [fx * x + cx, fy * y + cy]);
    if (Math.hypot(du - u, dv - v) < UNDISTORT_TOL_PX) break;
  }
  return [fx * x + cx, fy * y + cy];
}

/**
 * Project many points (Float32Array xyz...) at once into `out` (Float32Array uv..., NaN when
 * behind the camera). Hot path of the overlays: no allocation per point. `raw`: through the
 * camera's lens, as its raw image shows them (else pinhole pixels of K).
 */
export function projectAll(cam, T_world_camera, points, out, raw = false) {
  const M = invertRigid(T_world_camera);
  const { fx, fy, cx, cy } = cam;
  const [k1, k2, p1, p2, k3] = raw && hasLens(cam) ? cam.distortion : [0, 0, 0, 0, 0];
  const lens = k1 || k2 || p1 || p2 || k3;
  const [a, b, c] = M;
  for (let i = 0, j = 0; i < points.length; i += 3, j += 2) {
    const px = points[i];
    const py = points[i + 1];
    const pz = points[i + 2];
    const z = c[0] * px + c[1] * py + c[2] * pz + c[3];
    if (z <= 1e-6) {
      out[j] = NaN;
      out[j + 1] = NaN;
      continue;
    }
    let x = (a[0] * px + a[1] * py + a[2] * pz + a[3]) / z;
    let y = (b[0] * px + b[1] * py + b[2] * pz + b[3]) / z;
    if (lens) {
      const r2 = x * x + y * y;
      const radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
      const xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
      y = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
      x = xd;
    }
    out[j] = fx * x + cx;
    out[j + 1] = fy * y + cy;
  }
  return out;
}

/** A binary little-endian PLY of vertices (x y z float, red green blue uchar) as typed arrays. */
export function parsePly(buffer) {
  const bytes = new Uint8Array(buffer);
  const marker = "end_header\n";
  let headerEnd = -1;
  for (let i = 0; i < Math.min(bytes.length, 4096); i += 1) {
    if (bytes[i] === 0x65 && new TextDecoder().decode(bytes.subarray(i, i + marker.length)) === marker) {
      headerEnd = i + marker.length;
      break;
    }
  }
  if (headerEnd < 0) throw new Error("not a PLY file");
  const header = new TextDecoder().decode(bytes.subarray(0, headerEnd)).split("\n");
  if (!header.some((l) => l.startsWith("format binary_little_endian"))) throw new Error("PLY is not binary little-endian");
  let count = 0;
  const props = [];
  const sizes = { float: 4, float32: 4, double: 8, float64: 8, uchar: 1, uint8: 1 };
  for (const line of header) {
    const w = line.trim().split(/\s+/);
    if (w[0] === "element" && w[1] === "vertex") count = Number(w[2]);
    else if (w[0] === "property") props.push({ type: w[1], name: w[2] });
  }
  let stride = 0;
  const offset = {};
  for (const p of props) {
    offset[p.name] = { at: stride, type: p.type };
    stride += sizes[p.type] ?? 4;
  }
  const view = new DataView(buffer, headerEnd);
  const points = new Float32Array(count * 3);
  const colors = new Uint8Array(count * 3);
  const read = (o, base) => (o.type.startsWith("double") || o.type === "float64"
    ? view.getFloat64(base + o.at, true) : view.getFloat32(base + o.at, true));
  const hasColor = offset.red && offset.green && offset.blue;
  for (let i = 0; i < count; i += 1) {
    const base = i * stride;
    points[3 * i] = read(offset.x, base);
    points[3 * i + 1] = read(offset.y, base);
    points[3 * i + 2] = read(offset.z, base);
    if (hasColor) {
      colors[3 * i] = view.getUint8(base + offset.red.at);
      colors[3 * i + 1] = view.getUint8(base + offset.green.at);
      colors[3 * i + 2] = view.getUint8(base + offset.blue.at);
    }
  }
  return { points, colors, count };
}

/** A uniform subset of at most `max` points (and their colours). */
export function subsample(cloud, max) {
  if (cloud.count <= max) return cloud;
  const step = cloud.count / max;
  const points = new Float32Array(max * 3);
  const colors = new Uint8Array(max * 3);
  for (let k = 0; k < max; k += 1) {
    const i = Math.floor(k * step);
    points.set(cloud.points.subarray(3 * i, 3 * i + 3), 3 * k);
    colors.set(cloud.colors.subarray(3 * i, 3 * i + 3), 3 * k);
  }
  return { points, colors, count: max };
}
