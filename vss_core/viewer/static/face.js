// One textured depth surface, drawn as vss's preview renderer draws it
// (vss_core/render/renderer.py): a vertex per depth pixel centre over field_mm centred
// on the optical axis (capture-camera coordinates: x right, y down, z away from the
// camera), per-pixel normals and validity from the server's surface texture, fragments
// of validity < 1/2 discarded and the half-way contour anti-aliased, Lambert + ambient
// light on the linear albedo, sRGB out.  The head rotation turns the surface about a
// pivot head_radius_mm behind the clip's median face depth.  three.js world
// coordinates are the capture camera's with y and z flipped (y up, the camera looking
// down -z), so the front view is the capture camera's.
import * as THREE from "three";

const VERTEX = `
in vec2 xy;
in float z;
uniform mat4 modelViewMatrix;
uniform mat4 projectionMatrix;
uniform mat3 headRot;     // capture-camera coordinates
uniform float pivotZ;     // mm, on the optical axis
uniform vec3 shift;       // head translation after the rotation, mm
uniform float fallbackZ;  // depth of vertices without one (never drawn: validity 0)
uniform vec2 field;       // (x extent, y extent) mm
out vec2 vUv;
void main() {
  vec3 pivot = vec3(0.0, 0.0, pivotZ);
  vec3 p = headRot * (vec3(xy, z > 0.0 ? z : fallbackZ) - pivot) + pivot + shift;
  gl_Position = projectionMatrix * modelViewMatrix * vec4(p.x, -p.y, -p.z, 1.0);
  vUv = xy / field + 0.5;
}`;

const FRAGMENT = `
precision highp float;
uniform sampler2D albedo;   // sRGB8 texture: samples are linear
uniform sampler2D surface;  // rgb: (normal + 1) / 2, a: validity
uniform mat3 normalToView;  // capture-camera normal -> view space (head rotation included)
uniform vec3 light;         // towards the light, view space
uniform float ambient;
uniform float diffuse;
uniform int mode;           // 0 texture, 1 shaded geometry, 2 wireframe
in vec2 vUv;
out vec4 color;
${document.getElementById("srgb-glsl").textContent}
void main() {
  vec4 s = texture(surface, vUv);
  float cover = clamp((s.a - 0.5) / max(fwidth(s.a), 1e-3) + 0.5, 0.0, 1.0);
  if (s.a < 0.5 || cover <= 0.0) discard;
  vec3 a = mode == 0 ? texture(albedo, vUv).rgb : vec3(0.55);
  vec3 n = normalize(normalToView * (s.rgb * 2.0 - 1.0));
  float lam = max(dot(n, light), 0.0);
  color = vec4(to_srgb(a * (ambient + diffuse * lam)), mode == 2 ? 1.0 : cover);
}`;

/** Head rotation for [yaw, pitch, roll] degrees (vss_core.render.renderer.rotation_matrix):
 *  R = R_roll R_pitch R_yaw, in capture-camera coordinates, as a THREE.Matrix3. */
export function rotationMatrix(angles) {
  const [yaw, pitch, roll] = angles.map((a) => (a * Math.PI) / 180);
  const cy = Math.cos(yaw), sy = Math.sin(yaw);
  const cp = Math.cos(pitch), sp = Math.sin(pitch);
  const cr = Math.cos(roll), sr = Math.sin(roll);
  const rYaw = new THREE.Matrix3().set(cy, 0, -sy, 0, 1, 0, sy, 0, cy);
  const rPitch = new THREE.Matrix3().set(1, 0, 0, 0, cp, -sp, 0, sp, cp);
  const rRoll = new THREE.Matrix3().set(cr, -sr, 0, sr, cr, 0, 0, 0, 1);
  return rRoll.multiply(rPitch).multiply(rYaw);
}

const FLIP = new THREE.Matrix3().set(1, 0, 0, 0, -1, 0, 0, 0, -1);

/** Bytes of one frame of vss_core/viewer/wire.py (depth H x W, texture TH x TW). */
export function frameBytes(H, W, TH, TW) { return 16 + H * W * 8 + TH * TW * 4; }

/** Parse one frame of vss_core/viewer/wire.py. */
export function parseFrame(buf) {
  const head = new DataView(buf, 0, 16);
  const magic = String.fromCharCode(...new Uint8Array(buf, 0, 4));
  if (magic !== "VSF1") throw new Error(`frame: magic ${magic}; expected VSF1`);
  const H = head.getUint16(4, true), W = head.getUint16(6, true);
  const TH = head.getUint16(8, true), TW = head.getUint16(10, true);
  const expected = frameBytes(H, W, TH, TW);
  if (buf.byteLength !== expected) {
    throw new Error(`frame: ${buf.byteLength} bytes; expected ${expected}`);
  }
  return {
    H, W, TH, TW, median: head.getFloat32(12, true),
    z: new Float32Array(buf, 16, H * W),
    surface: new Uint8Array(buf, 16 + H * W * 4, H * W * 4),
    albedo: new Uint8Array(buf, 16 + H * W * 8, TH * TW * 4),
  };
}

export class Face {
  /** @param geom the server's geometry (depth_shape, texture_shape, field_mm, light ...) */
  constructor(geom) {
    const [H, W] = geom.depth_shape;
    const [TH, TW] = geom.texture_shape;
    const [fy, fx] = geom.field_mm;
    this.H = H; this.W = W;
    const xy = new Float32Array(H * W * 2);
    for (let r = 0; r < H; r++) {
      for (let c = 0; c < W; c++) {
        xy[2 * (r * W + c)] = ((c + 0.5) * fx) / W - fx / 2;
        xy[2 * (r * W + c) + 1] = ((r + 0.5) * fy) / H - fy / 2;
      }
    }
    // per frame, only the quads whose four corners have depth are drawn (as in the
    // preview renderer): the rest would be discarded fragment by fragment anyway
    const index = new Uint32Array((H - 1) * (W - 1) * 6);
    const g = new THREE.BufferGeometry();
    g.setAttribute("xy", new THREE.BufferAttribute(xy, 2));
    this.zAttr = new THREE.BufferAttribute(new Float32Array(H * W), 1);
    this.zAttr.setUsage(THREE.DynamicDrawUsage);
    g.setAttribute("z", this.zAttr);
    // unused by the shaders: three.js builds the wireframe mode's line index only for a
    // geometry with a position attribute
    g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(H * W * 3), 3));
    this.index = new THREE.BufferAttribute(index, 1);
    this.index.setUsage(THREE.DynamicDrawUsage);
    g.setIndex(this.index);
    g.setDrawRange(0, 0);  // nothing until the first frame
    this.geometry = g;
    this.surface = new THREE.DataTexture(new Uint8Array(H * W * 4), W, H,
      THREE.RGBAFormat, THREE.UnsignedByteType);
    this.albedo = new THREE.DataTexture(new Uint8Array(TH * TW * 4), TW, TH,
      THREE.RGBAFormat, THREE.UnsignedByteType);
    this.albedo.colorSpace = THREE.SRGBColorSpace;
    for (const t of [this.surface, this.albedo]) {
      t.minFilter = t.magFilter = THREE.LinearFilter;
      t.generateMipmaps = false;
      t.wrapS = t.wrapT = THREE.ClampToEdgeWrapping;
    }
    const [lx, ly, lz] = geom.light_dir;
    this.uniforms = {
      headRot: { value: new THREE.Matrix3() },
      pivotZ: { value: 0 },
      shift: { value: new THREE.Vector3() },
      fallbackZ: { value: 0 },
      field: { value: new THREE.Vector2(fx, fy) },
      albedo: { value: this.albedo },
      surface: { value: this.surface },
      normalToView: { value: new THREE.Matrix3() },
      // towards the light: x right, y down, z towards the camera -> view space (y up)
      light: { value: new THREE.Vector3(lx, -ly, lz).normalize() },
      ambient: { value: geom.ambient },
      diffuse: { value: geom.diffuse },
      mode: { value: 0 },
    };
    this.material = new THREE.RawShaderMaterial({
      glslVersion: THREE.GLSL3, vertexShader: VERTEX, fragmentShader: FRAGMENT,
      uniforms: this.uniforms, side: THREE.DoubleSide, transparent: true,
      depthWrite: true, depthTest: true,
    });
    this.mesh = new THREE.Mesh(g, this.material);
    this.mesh.frustumCulled = false;
    this.headRadius = geom.head_radius_mm;
    this.angles = [0, 0, 0];
    this.loaded = false;
  }

  /** The rotation centre: head_radius_mm behind the clip's median face depth. */
  setPivot(medianMm) {
    this.uniforms.pivotZ.value = medianMm + this.headRadius;
    this.uniforms.fallbackZ.value = medianMm;
  }

  get pivotZ() { return this.uniforms.pivotZ.value; }

  setMode(name) {
    this.uniforms.mode.value = { texture: 0, shaded: 1, wireframe: 2 }[name];
    this.material.wireframe = name === "wireframe";
  }

  setAngles(angles) {
    this.angles = angles;
    this.uniforms.headRot.value.copy(rotationMatrix(angles));
  }

  /** Head translation [x, y, z] mm (capture-camera axes), after the rotation. */
  setShift(mm) { this.uniforms.shift.value.set(mm[0], mm[1], mm[2]); }

  /** Upload one parsed frame. */
  upload(f) {
    if (f.H !== this.H || f.W !== this.W) {
      throw new Error(`frame is ${f.H}x${f.W}; expected ${this.H}x${this.W}`);
    }
    this.zAttr.array.set(f.z);
    this.zAttr.needsUpdate = true;
    const count = this.quads(f.z);
    this.index.clearUpdateRanges();
    this.index.addUpdateRange(0, count);
    this.index.needsUpdate = true;
    this.geometry.setDrawRange(0, count);
    this.surface.image.data = f.surface;
    this.surface.needsUpdate = true;
    this.albedo.image.data = f.albedo;
    this.albedo.needsUpdate = true;
    this.loaded = true;
  }

  /** Fill the index with the quads whose corners all have depth; returns its length. */
  quads(z) {
    const H = this.H, W = this.W, index = this.index.array;
    let o = 0;
    for (let r = 0; r < H - 1; r++) {
      let a = r * W;
      for (let c = 0; c < W - 1; c++, a++) {
        if (z[a] > 0 && z[a + 1] > 0 && z[a + W] > 0 && z[a + W + 1] > 0) {
          index[o] = a; index[o + 1] = a + W; index[o + 2] = a + 1;
          index[o + 3] = a + 1; index[o + 4] = a + W; index[o + 5] = a + W + 1;
          o += 6;
        }
      }
    }
    return o;
  }

  /** Per draw: the normal matrix for this camera (view <- world <- camera <- head). */
  beforeDraw(camera) {
    const view = new THREE.Matrix3().setFromMatrix4(camera.matrixWorldInverse);
    this.uniforms.normalToView.value.copy(view.multiply(FLIP).multiply(rotationMatrix(this.angles)));
  }
}
