// viewer.js: a small WebGL 1 viewer for quad meshes, cross fields and singularities.
//
// No libraries. Exposes window.CrossgenViewer with:
//   parseOBJ(text) -> {positions: Float32Array (n*3), polygons: Array<Array<int>>}
//   parseNPZ(arrayBuffer) -> Promise<{name: {data: TypedArray, shape: int[]}}>
//   new Viewer(canvas) with setQuadMesh(mesh), setCrossField(npz), setLayer(name, on),
//   setShade("field" | "quads" | "none"), reset()
// The crosses are drawn on the surface they belong to: cross_field.npz carries that surface
// (vertices, faces; points are the face centroids), shaded by default; the quad mesh is drawn
// as edges over it, or shaded instead with setShade("quads").
// Orbit: drag (mouse or one finger) rotates, wheel or pinch zooms, double click resets.
(function () {
  "use strict";

  // ---------------------------------------------------------------- parsing

  /** Parse Wavefront OBJ text: vertices and polygons (0-based; any polygon size). */
  function parseOBJ(text) {
    const positions = [];
    const polygons = [];
    const lines = text.split("\n");
    for (let i = 0; i < lines.length; i++) {
      const line = lines[i].trim();
      if (line.startsWith("v ")) {
        const p = line.split(/\s+/);
        positions.push(+p[1], +p[2], +p[3]);
      } else if (line.startsWith("f ")) {
        const p = line.split(/\s+/).slice(1);
        const nv = positions.length / 3;
        const poly = p.map((tok) => {
          const k = parseInt(tok.split("/")[0], 10);
          return k < 0 ? nv + k : k - 1; // negative indices count from the end
        });
        if (poly.length >= 3 && poly.every((k) => k >= 0 && k < nv)) polygons.push(poly);
      }
    }
    return { positions: new Float32Array(positions), polygons: polygons };
  }

  function readU16(view, at) { return view.getUint16(at, true); }
  function readU32(view, at) { return view.getUint32(at, true); }
  function readU64(view, at) { return readU32(view, at) + readU32(view, at + 4) * 4294967296; }

  /** Entries of a zip file from its central directory (zip64 aware). */
  function zipEntries(buffer) {
    const view = new DataView(buffer);
    let eocd = -1;
    for (let i = buffer.byteLength - 22; i >= Math.max(0, buffer.byteLength - 65557); i--) {
      if (readU32(view, i) === 0x06054b50) { eocd = i; break; }
    }
    if (eocd < 0) throw new Error("not a zip file (no end of central directory)");
    let count = readU16(view, eocd + 10);
    let offset = readU32(view, eocd + 16);
    if (offset === 0xffffffff || count === 0xffff) { // zip64 end of central directory
      const locator = eocd - 20;
      if (readU32(view, locator) !== 0x07064b50) throw new Error("bad zip64 locator");
      const eocd64 = readU64(view, locator + 8);
      count = readU64(view, eocd64 + 32);
      offset = readU64(view, eocd64 + 48);
    }
    const entries = [];
    for (let k = 0; k < count; k++) {
      if (readU32(view, offset) !== 0x02014b50) throw new Error("bad zip central directory");
      const method = readU16(view, offset + 10);
      let csize = readU32(view, offset + 20);
      let usize = readU32(view, offset + 24);
      const nameLen = readU16(view, offset + 28);
      const extraLen = readU16(view, offset + 30);
      const commentLen = readU16(view, offset + 32);
      let local = readU32(view, offset + 42);
      const name = new TextDecoder().decode(new Uint8Array(buffer, offset + 46, nameLen));
      // zip64 extra field: the 0xffffffff fields, in order usize, csize, local offset
      let at = offset + 46 + nameLen;
      const end = at + extraLen;
      while (at + 4 <= end) {
        const id = readU16(view, at);
        const size = readU16(view, at + 2);
        if (id === 0x0001) {
          let q = at + 4;
          if (usize === 0xffffffff) { usize = readU64(view, q); q += 8; }
          if (csize === 0xffffffff) { csize = readU64(view, q); q += 8; }
          if (local === 0xffffffff) { local = readU64(view, q); q += 8; }
        }
        at += 4 + size;
      }
      const dataStart = local + 30 + readU16(view, local + 26) + readU16(view, local + 28);
      entries.push({ name: name, method: method, data: new Uint8Array(buffer, dataStart, csize) });
      offset += 46 + nameLen + extraLen + commentLen;
    }
    return entries;
  }

  async function inflateRaw(bytes) {
    if (typeof DecompressionStream === "undefined") throw new Error("compressed npz not supported");
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate-raw"));
    return new Uint8Array(await new Response(stream).arrayBuffer());
  }

  const NPY_TYPES = {
    "<f4": Float32Array, "<f8": Float64Array, "<i4": Int32Array, "<u4": Uint32Array,
    "<i2": Int16Array, "<u2": Uint16Array, "|i1": Int8Array, "|u1": Uint8Array, "|b1": Uint8Array,
    "<i8": "int64", "<u8": "int64",
  };

  /** Row-major copy of a (rows, cols) row-major array's transpose. */
  function transpose(data, rows, cols) {
    const out = new data.constructor(data.length);
    for (let r = 0; r < rows; r++) {
      for (let c = 0; c < cols; c++) out[c * rows + r] = data[r * cols + c];
    }
    return out;
  }

  /** Parse one .npy file (little-endian numeric, C order) -> {data, shape}. */
  function parseNPY(bytes) {
    const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    if (bytes[0] !== 0x93 || String.fromCharCode(...bytes.subarray(1, 6)) !== "NUMPY") {
      throw new Error("not an .npy array");
    }
    const major = bytes[6];
    const headerLen = major === 1 ? readU16(view, 8) : readU32(view, 8);
    const start = major === 1 ? 10 : 12;
    const header = new TextDecoder().decode(bytes.subarray(start, start + headerLen));
    const descr = /'descr':\s*'([^']+)'/.exec(header)[1];
    const fortran = /'fortran_order':\s*True/.test(header);
    const shapeText = /'shape':\s*\(([^)]*)\)/.exec(header)[1];
    const shape = shapeText.split(",").map((s) => s.trim()).filter((s) => s).map(Number);
    const count = shape.reduce((a, b) => a * b, 1);
    const type = NPY_TYPES[descr];
    if (!type) throw new Error("npy dtype " + descr + " not supported");
    const body = bytes.slice(start + headerLen); // copy: typed arrays need aligned offsets
    let data;
    if (type === "int64") {
      const wide = new BigInt64Array(body.buffer, 0, count);
      data = Float64Array.from(wide, (x) => Number(x));
    } else {
      data = new type(body.buffer, 0, count);
    }
    if (fortran && shape.length === 2) data = transpose(data, shape[1], shape[0]);
    else if (fortran && shape.length > 2) throw new Error("fortran-order npy above 2-d not supported");
    return { data: data, shape: shape };
  }

  /** Parse an .npz (zip of .npy files; stored or deflated) -> {name: {data, shape}}. */
  async function parseNPZ(buffer) {
    const arrays = {};
    for (const entry of zipEntries(buffer)) {
      if (!entry.name.endsWith(".npy")) continue;
      let bytes = entry.data;
      if (entry.method === 8) bytes = await inflateRaw(bytes);
      else if (entry.method !== 0) throw new Error("zip method " + entry.method + " not supported");
      arrays[entry.name.slice(0, -4)] = parseNPY(bytes);
    }
    return arrays;
  }

  // ---------------------------------------------------------------- math

  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2);
    const nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1,
      0, 0, 2 * far * near * nf, 0]);
  }

  function lookAt(eye, target, up) {
    const z = normalize(sub(eye, target));
    const x = normalize(cross(up, z));
    const y = cross(z, x);
    return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
      -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
  }

  function multiply(a, b) { // column-major 4x4: a * b
    const out = new Float32Array(16);
    for (let c = 0; c < 4; c++) {
      for (let r = 0; r < 4; r++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        out[c * 4 + r] = s;
      }
    }
    return out;
  }

  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) {
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  }
  function normalize(a) {
    const l = Math.hypot(a[0], a[1], a[2]) || 1;
    return [a[0] / l, a[1] / l, a[2] / l];
  }

  // ---------------------------------------------------------------- shaders

  const SURFACE_VS = `
    attribute vec3 position; attribute vec3 normal;
    uniform mat4 mvp; uniform mat4 view; varying vec3 vNormal;
    void main() { vNormal = mat3(view) * normal; gl_Position = mvp * vec4(position, 1.0); }`;
  const SURFACE_FS = `
    precision mediump float; varying vec3 vNormal; uniform vec3 color;
    void main() {
      vec3 n = normalize(vNormal);
      float lambert = abs(dot(n, normalize(vec3(0.35, 0.55, 1.0))));
      gl_FragColor = vec4(color * (0.3 + 0.7 * lambert), 1.0);
    }`;
  const LINE_VS = `
    attribute vec3 position; attribute vec3 color; attribute vec3 normal;
    uniform mat4 mvp; uniform mat4 view; uniform float lift; uniform float fade;
    uniform float pointSize; varying vec3 vColor; varying float vFacing;
    void main() {
      vColor = color; gl_Position = mvp * vec4(position, 1.0);
      vFacing = fade > 0.5 ? abs((mat3(view) * normal).z) : 1.0;
      gl_Position.z -= lift * gl_Position.w; gl_PointSize = pointSize;
    }`;
  const LINE_FS = `
    precision mediump float; varying vec3 vColor; varying float vFacing; uniform float round;
    void main() {
      if (vFacing < 0.3) discard; // crosses seen edge-on near the silhouette clutter the view
      if (round > 0.5) {
        vec2 d = gl_PointCoord - vec2(0.5);
        float r = length(d);
        if (r > 0.5) discard;
        gl_FragColor = vec4(r > 0.38 ? vec3(0.08) : vColor, 1.0);
      } else { gl_FragColor = vec4(vColor, 1.0); }
    }`;

  function compile(gl, vsText, fsText) {
    const program = gl.createProgram();
    for (const [type, text] of [[gl.VERTEX_SHADER, vsText], [gl.FRAGMENT_SHADER, fsText]]) {
      const shader = gl.createShader(type);
      gl.shaderSource(shader, text);
      gl.compileShader(shader);
      if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
        throw new Error("shader: " + gl.getShaderInfoLog(shader));
      }
      gl.attachShader(program, shader);
    }
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) {
      throw new Error("program: " + gl.getProgramInfoLog(program));
    }
    return program;
  }

  // ---------------------------------------------------------------- geometry

  const SING_COLORS = { 1: [0.84, 0.16, 0.16], "-1": [0.12, 0.35, 0.86], other: [0.94, 0.67, 0] };

  /** Flat-shaded triangles and the unique edges of polygons. */
  function meshBuffers(mesh) {
    const P = mesh.positions;
    const tri = [];
    const nrm = [];
    const edges = new Set();
    const edgeList = [];
    let area = 0;
    for (const poly of mesh.polygons) {
      // polygon normal (Newell) for flat shading of the whole polygon
      let nx = 0, ny = 0, nz = 0;
      for (let i = 0; i < poly.length; i++) {
        const a = poly[i] * 3, b = poly[(i + 1) % poly.length] * 3;
        nx += (P[a + 1] - P[b + 1]) * (P[a + 2] + P[b + 2]);
        ny += (P[a + 2] - P[b + 2]) * (P[a] + P[b]);
        nz += (P[a] - P[b]) * (P[a + 1] + P[b + 1]);
        const lo = Math.min(poly[i], poly[(i + 1) % poly.length]);
        const hi = Math.max(poly[i], poly[(i + 1) % poly.length]);
        const key = lo * 4294967296 + hi;
        if (lo !== hi && !edges.has(key)) { edges.add(key); edgeList.push(lo, hi); }
      }
      area += 0.5 * Math.hypot(nx, ny, nz);
      const n = normalize([nx, ny, nz]);
      for (let j = 1; j + 1 < poly.length; j++) {
        for (const k of [poly[0], poly[j], poly[j + 1]]) {
          tri.push(P[k * 3], P[k * 3 + 1], P[k * 3 + 2]);
          nrm.push(n[0], n[1], n[2]);
        }
      }
    }
    const lines = new Float32Array(edgeList.length * 3);
    for (let i = 0; i < edgeList.length; i++) lines.set(P.subarray(edgeList[i] * 3, edgeList[i] * 3 + 3), i * 3);
    return { triangles: new Float32Array(tri), normals: new Float32Array(nrm), edges: lines, area: area };
  }

  /** Flat-shaded triangles of the field's own surface (npz vertices + faces), or null. */
  function fieldSurfaceBuffers(npz) {
    if (!npz.vertices || !npz.faces) return null;
    const P = npz.vertices.data, F = npz.faces.data, N = npz.normals ? npz.normals.data : null;
    const f = npz.faces.shape[0];
    const tri = new Float32Array(f * 9);
    const nrm = new Float32Array(f * 9);
    let area = 0;
    for (let t = 0; t < f; t++) {
      const a = F[t * 3] * 3, b = F[t * 3 + 1] * 3, c = F[t * 3 + 2] * 3;
      const e1 = [P[b] - P[a], P[b + 1] - P[a + 1], P[b + 2] - P[a + 2]];
      const e2 = [P[c] - P[a], P[c + 1] - P[a + 1], P[c + 2] - P[a + 2]];
      const cr = cross(e1, e2);
      area += 0.5 * Math.hypot(cr[0], cr[1], cr[2]);
      const n = N ? [N[t * 3], N[t * 3 + 1], N[t * 3 + 2]] : normalize(cr);
      for (let k = 0; k < 3; k++) {
        const v = F[t * 3 + k] * 3;
        tri.set([P[v], P[v + 1], P[v + 2]], t * 9 + k * 3);
        nrm.set(n, t * 9 + k * 3);
      }
    }
    return { triangles: tri, normals: nrm, area: area };
  }

  /** Line segments of crosses (at most maxCrosses) and coloured singularity points. */
  function fieldBuffers(npz, spacing, maxCrosses) {
    const P = npz.points.data, U = npz.u.data, V = npz.v.data;
    const N = npz.normals ? npz.normals.data : null;
    const n = npz.points.shape[0];
    const stride = Math.max(1, Math.ceil(n / maxCrosses));
    const count = Math.ceil(n / stride);
    const half = 0.38 * spacing * Math.sqrt(stride); // arm length: under half the spacing
    // with normals, each cross is drawn twice, just above and just below its face, so one copy
    // shows whichever way the faces are wound (and on both sides of an open surface)
    const sides = N ? [1, -1] : [0];
    const seg = new Float32Array(count * 12 * sides.length);
    const segNormals = new Float32Array(count * 12 * sides.length);
    const anchors = new Float32Array(count * 3); // where each cross sits on the surface
    const lift = N ? 0.15 * half : 0; // distance from the surface, along its normal
    let w = 0;
    for (let i = 0; i < n; i += stride) {
      anchors.set(P.subarray(i * 3, i * 3 + 3), (i / stride) * 3);
      for (const side of sides) {
        const c = [0, 1, 2].map((d) => P[i * 3 + d] + (N ? side * N[i * 3 + d] * lift : 0));
        for (let k = 0; N && k < 4; k++) segNormals.set(N.subarray(i * 3, i * 3 + 3), w + 3 * k);
        for (const D of [U, V]) {
          for (const s of [-half, half]) {
            seg[w++] = c[0] + s * D[i * 3]; seg[w++] = c[1] + s * D[i * 3 + 1]; seg[w++] = c[2] + s * D[i * 3 + 2];
          }
        }
      }
    }
    const sing = npz.singularities ? npz.singularities.data : new Float32Array(0);
    const index = npz.index ? npz.index.data : new Int32Array(0);
    const colors = new Float32Array(sing.length);
    for (let i = 0; i < sing.length / 3; i++) {
      colors.set(SING_COLORS[index[i]] || SING_COLORS.other, i * 3);
    }
    return {
      crosses: seg.subarray(0, w), crossNormals: N ? segNormals.subarray(0, w) : null,
      singularities: new Float32Array(sing), singColors: colors,
      glyphs: { anchors: anchors, stride: stride, lift: lift, half: half, sides: sides.length },
    };
  }

  function bounds(positions) {
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < positions.length; i += 3) {
      for (let d = 0; d < 3; d++) {
        lo[d] = Math.min(lo[d], positions[i + d]);
        hi[d] = Math.max(hi[d], positions[i + d]);
      }
    }
    const centre = [0, 1, 2].map((d) => 0.5 * (lo[d] + hi[d]));
    const radius = 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) || 1;
    return { centre: centre, radius: radius };
  }

  // ---------------------------------------------------------------- viewer

  class Viewer {
    constructor(canvas) {
      this.canvas = canvas;
      const gl = canvas.getContext("webgl", { antialias: true, preserveDrawingBuffer: true });
      if (!gl) throw new Error("WebGL is not available in this browser");
      this.gl = gl;
      this.surfaceProgram = compile(gl, SURFACE_VS, SURFACE_FS);
      this.lineProgram = compile(gl, LINE_VS, LINE_FS);
      this.buffers = {};
      this.layers = { surface: true, edges: true, crosses: true, singularities: true };
      this.shade = "field"; // which surface is shaded: the field's ("field"), the quad mesh's
      this.frame = { centre: [0, 0, 0], radius: 1 };
      this.reset();
      this._bindInput();
      this._resizeObserver = new ResizeObserver(() => this.draw());
      this._resizeObserver.observe(canvas);
    }

    reset() {
      this.azimuth = -0.6; this.elevation = 0.35; this.zoom = 1;
      this.draw();
    }

    setLayer(name, on) { this.layers[name] = on; this.draw(); }

    /** Shade the field's surface ("field"), the quad mesh ("quads") or nothing ("none"). */
    setShade(name) {
      if (["field", "quads", "none"].indexOf(name) < 0) throw new Error("unknown surface " + name);
      this.shade = name;
      this.draw();
    }

    /** The surface shaded now: "field", "quads" or null (falls back to what is loaded). */
    shadedSurface() {
      const B = this.buffers;
      if (!this.layers.surface || this.shade === "none") return null;
      if (this.shade === "field" && B.fieldTriangles) return "field";
      if (B.triangles) return "quads";
      return B.fieldTriangles ? "field" : null;
    }

    _upload(name, data, extra) {
      const gl = this.gl;
      if (!this.buffers[name]) this.buffers[name] = { buffer: gl.createBuffer() };
      const entry = this.buffers[name];
      gl.bindBuffer(gl.ARRAY_BUFFER, entry.buffer);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      entry.count = data.length / 3;
      Object.assign(entry, extra || {});
    }

    /** Show a quad mesh {positions, polygons} (from parseOBJ); frames the camera on it. */
    setQuadMesh(mesh) {
      const b = meshBuffers(mesh);
      this._upload("triangles", b.triangles);
      this._upload("normals", b.normals);
      this._upload("edges", b.edges);
      this._upload("edgeColors", constantColors(b.edges.length / 3, [0.16, 0.16, 0.18]));
      this.frame = bounds(mesh.positions);
      this.area = b.area;
      this.meshStats = { vertices: mesh.positions.length / 3, polygons: mesh.polygons.length };
      this.draw();
    }

    /** Show a cross field npz (points, normals, u, v, singularities, index; vertices, faces). */
    setCrossField(npz, maxCrosses) {
      const surface = fieldSurfaceBuffers(npz);
      let area = this.area;
      if (surface) {
        this._upload("fieldTriangles", surface.triangles);
        this._upload("fieldNormals", surface.normals);
        this.fieldStats = { vertices: npz.vertices.shape[0], faces: npz.faces.shape[0] };
        area = surface.area;
      }
      if (!this.buffers.triangles) {
        this.frame = bounds(surface ? npz.vertices.data : npz.points.data);
        if (!surface) area = 4 * Math.PI * this.frame.radius * this.frame.radius;
      }
      const n = Math.max(npz.points.shape[0], 1);
      const spacing = Math.sqrt(area / n); // mean distance between field samples
      const f = fieldBuffers(npz, spacing, maxCrosses || 6000);
      this.glyphs = f.glyphs;
      this.crossSegments = f.crosses;
      this._upload("crosses", f.crosses);
      this._upload("crossColors", constantColors(f.crosses.length / 3, [0.09, 0.13, 0.27]));
      this.fadeCrosses = f.crossNormals !== null;
      if (f.crossNormals) this._upload("crossNormals", f.crossNormals);
      this._upload("singularities", f.singularities);
      this._upload("singColors", f.singColors);
      this.draw();
    }

    _bindInput() {
      const c = this.canvas;
      const pointers = new Map();
      let pinch = 0;
      c.addEventListener("pointerdown", (e) => { c.setPointerCapture(e.pointerId); pointers.set(e.pointerId, [e.clientX, e.clientY]); });
      const up = (e) => { pointers.delete(e.pointerId); pinch = 0; };
      c.addEventListener("pointerup", up);
      c.addEventListener("pointercancel", up);
      c.addEventListener("pointermove", (e) => {
        if (!pointers.has(e.pointerId)) return;
        const [x0, y0] = pointers.get(e.pointerId);
        pointers.set(e.pointerId, [e.clientX, e.clientY]);
        if (pointers.size === 1) {
          this.azimuth -= (e.clientX - x0) * 0.01;
          this.elevation = Math.max(-1.55, Math.min(1.55, this.elevation + (e.clientY - y0) * 0.01));
        } else if (pointers.size === 2) {
          const [a, b] = [...pointers.values()];
          const d = Math.hypot(a[0] - b[0], a[1] - b[1]);
          if (pinch > 0) this.zoom = Math.max(0.2, Math.min(20, this.zoom * d / pinch));
          pinch = d;
        }
        this.draw();
      });
      c.addEventListener("wheel", (e) => {
        e.preventDefault();
        this.zoom = Math.max(0.2, Math.min(20, this.zoom * Math.exp(-e.deltaY * 0.001)));
        this.draw();
      }, { passive: false });
      c.addEventListener("dblclick", () => this.reset());
    }

    draw() {
      if (this._pending) return;
      this._pending = true;
      requestAnimationFrame(() => { this._pending = false; this.render(); });
    }

    /** Draw one frame now (the page's test reads the pixels afterwards). */
    render() {
      const gl = this.gl, c = this.canvas;
      const dpr = window.devicePixelRatio || 1;
      const w = Math.max(1, Math.round(c.clientWidth * dpr)), h = Math.max(1, Math.round(c.clientHeight * dpr));
      if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
      gl.viewport(0, 0, w, h);
      gl.clearColor(0.965, 0.965, 0.957, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      const r = this.frame.radius, t = this.frame.centre;
      const dist = 2.3 * r / this.zoom;
      const ce = Math.cos(this.elevation);
      const eye = [t[0] + dist * ce * Math.sin(this.azimuth), t[1] + dist * Math.sin(this.elevation),
        t[2] + dist * ce * Math.cos(this.azimuth)];
      const view = lookAt(eye, t, [0, 1, 0]);
      // 0.7 rad across the narrower side, so a phone in portrait sees the whole shape
      const fovy = w >= h ? 0.7 : 2 * Math.atan(Math.tan(0.35) * h / w);
      const proj = perspective(fovy, w / h, Math.max(dist - 2 * r, dist * 0.01), dist + 2 * r);
      const mvp = multiply(proj, view);
      const B = this.buffers;
      const shaded = this.shadedSurface();
      if (shaded) {
        const [tri, nrm] = shaded === "field" ? [B.fieldTriangles, B.fieldNormals] : [B.triangles, B.normals];
        const p = this.surfaceProgram;
        gl.useProgram(p);
        gl.enable(gl.POLYGON_OFFSET_FILL);
        gl.polygonOffset(1, 1);
        gl.uniformMatrix4fv(gl.getUniformLocation(p, "mvp"), false, mvp);
        gl.uniformMatrix4fv(gl.getUniformLocation(p, "view"), false, view);
        gl.uniform3fv(gl.getUniformLocation(p, "color"), [0.87, 0.82, 0.72]);
        this._attrib(p, "position", tri);
        this._attrib(p, "normal", nrm);
        gl.drawArrays(gl.TRIANGLES, 0, tri.count);
        this._disableAttribs();
        gl.disable(gl.POLYGON_OFFSET_FILL);
      }
      // quad edges are chords of the curved field surface: lift them in depth to stay visible
      const edgeLift = shaded === "field" ? 0.001 : 0.0;
      const lines = [["edges", "edgeColors", gl.LINES, edgeLift], ["crosses", "crossColors", gl.LINES, 0.0],
        ["singularities", "singColors", gl.POINTS, 0.002]];
      for (const [name, colors, mode, lift] of lines) {
        if (!this.layers[name] || !B[name] || !B[name].count) continue;
        const p = this.lineProgram;
        gl.useProgram(p);
        gl.uniformMatrix4fv(gl.getUniformLocation(p, "mvp"), false, mvp);
        gl.uniform1f(gl.getUniformLocation(p, "lift"), lift);
        gl.uniform1f(gl.getUniformLocation(p, "pointSize"), 9 * dpr);
        gl.uniform1f(gl.getUniformLocation(p, "round"), mode === gl.POINTS ? 1 : 0);
        const fade = name === "crosses" && this.fadeCrosses;
        gl.uniform1f(gl.getUniformLocation(p, "fade"), fade ? 1 : 0);
        gl.uniformMatrix4fv(gl.getUniformLocation(p, "view"), false, view);
        this._attrib(p, "position", B[name]);
        this._attrib(p, "color", B[colors]);
        if (fade) this._attrib(p, "normal", B.crossNormals);
        gl.drawArrays(mode, 0, B[name].count);
        this._disableAttribs();
      }
      this.frames = (this.frames || 0) + 1;
      this.lastShaded = shaded;
    }

    _attrib(program, name, entry) {
      const gl = this.gl;
      const loc = gl.getAttribLocation(program, name);
      if (loc < 0) return;
      gl.bindBuffer(gl.ARRAY_BUFFER, entry.buffer);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
      this._enabled = (this._enabled || []).concat([loc]);
    }

    _disableAttribs() {
      for (const loc of this._enabled || []) this.gl.disableVertexAttribArray(loc);
      this._enabled = [];
    }
  }

  function constantColors(count, rgb) {
    const out = new Float32Array(count * 3);
    for (let i = 0; i < count; i++) out.set(rgb, i * 3);
    return out;
  }

  window.CrossgenViewer = { Viewer: Viewer, parseOBJ: parseOBJ, parseNPZ: parseNPZ, parseNPY: parseNPY };
})();
