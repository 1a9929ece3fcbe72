/* muqi 3D viewer: plain WebGL 1, no library, works offline.
 *
 * Data (JSON in the script element #muqi-viewer-data): positions are float32 offsets from a float64
 * local origin (grid metres), so that the page keeps grid precision.
 *   origin [x, y, z]; pos: base64 <f4 (N*3), points in a seeded random order so that every prefix
 *   is a uniform subset (levels of detail = prefix counts); levels [n0 < n1 < ... = N];
 *   scalars [{name, data: base64 <f4 (N) or null = height, lo, hi, diverging}];
 *   mesh null | {pos: base64 <f4 (V*3), idx: base64 <u4 (F*3)}.
 * Mouse: left drag orbits, right drag (or shift + left) pans, the wheel zooms, a click picks.
 * window.muqiViewer: {ready, error, count, origin, pickWorld(x, y, z), pickScreen(px, py),
 *   distance(), picks(), nonBlankFraction(), project(x, y, z), render(), setColour(name),
 *   setMesh(on)}; picks and coordinates are in the cloud's frame (origin added back).
 */
(function () {
  "use strict";
  var root = document.getElementById("muqi-viewer");
  var D = JSON.parse(document.getElementById("muqi-viewer-data").textContent);
  var canvas = document.getElementById("muqi-canvas");
  var measureEl = document.getElementById("muqi-measure");
  var pickEl = document.getElementById("muqi-pick");
  var BG = [0.11, 0.12, 0.14];
  var api = { ready: false, error: null };
  window.muqiViewer = api;

  function f32(b64) {
    var s = atob(b64), n = s.length, u = new Uint8Array(n);
    for (var i = 0; i < n; i++) u[i] = s.charCodeAt(i);
    return new Float32Array(u.buffer);
  }
  function u32(b64) {
    var s = atob(b64), n = s.length, u = new Uint8Array(n);
    for (var i = 0; i < n; i++) u[i] = s.charCodeAt(i);
    return new Uint32Array(u.buffer);
  }

  var gl = canvas.getContext("webgl", { preserveDrawingBuffer: true, antialias: false });
  if (!gl) {
    api.error = "WebGL is not available in this browser";
    measureEl.textContent = api.error;
    return;
  }

  // ---- data
  var P = f32(D.pos), N = P.length / 3, O = D.origin;
  var levels = D.levels;
  var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  function grow(a) {
    for (var i = 0; i < a.length; i += 3) {
      for (var k = 0; k < 3; k++) {
        if (a[i + k] < lo[k]) lo[k] = a[i + k];
        if (a[i + k] > hi[k]) hi[k] = a[i + k];
      }
    }
  }
  grow(P);
  var M = null;
  if (D.mesh) {
    // flat normals: one vertex per triangle corner (drawArrays needs no uint index extension)
    var mv = f32(D.mesh.pos), mi = u32(D.mesh.idx), nt = mi.length / 3;
    var mp = new Float32Array(nt * 9), mn = new Float32Array(nt * 9);
    for (var t = 0; t < nt; t++) {
      var a = mi[3 * t] * 3, b = mi[3 * t + 1] * 3, c = mi[3 * t + 2] * 3;
      var ux = mv[b] - mv[a], uy = mv[b + 1] - mv[a + 1], uz = mv[b + 2] - mv[a + 2];
      var vx = mv[c] - mv[a], vy = mv[c + 1] - mv[a + 1], vz = mv[c + 2] - mv[a + 2];
      var nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      var l = Math.sqrt(nx * nx + ny * ny + nz * nz) || 1;
      var ids = [a, b, c];
      for (var j = 0; j < 3; j++) {
        for (var k = 0; k < 3; k++) mp[9 * t + 3 * j + k] = mv[ids[j] + k];
        mn[9 * t + 3 * j] = nx / l;
        mn[9 * t + 3 * j + 1] = ny / l;
        mn[9 * t + 3 * j + 2] = nz / l;
      }
    }
    grow(mv);
    M = { pos: mp, nrm: mn, n: nt * 3 };
  }
  if (!(lo[0] <= hi[0])) { lo = [-1, -1, -1]; hi = [1, 1, 1]; }

  // ---- shaders
  var CMAP =
    "vec3 cmap(float s, float div){" +
    " if (div > 0.5) {" + // blue - white - red for signed values
    "  vec3 c0 = vec3(0.23, 0.30, 0.75), c1 = vec3(0.87, 0.87, 0.87), c2 = vec3(0.71, 0.02, 0.15);" +
    "  return s < 0.5 ? mix(c0, c1, s * 2.0) : mix(c1, c2, s * 2.0 - 1.0); }" +
    " vec3 a = vec3(0.27, 0.00, 0.33), b = vec3(0.23, 0.32, 0.55), c = vec3(0.13, 0.57, 0.55)," +
    "  d = vec3(0.37, 0.79, 0.38), e = vec3(0.99, 0.91, 0.14);" + // viridis, 5 stops
    " float x = s * 4.0;" +
    " if (x < 1.0) return mix(a, b, x); if (x < 2.0) return mix(b, c, x - 1.0);" +
    " if (x < 3.0) return mix(c, d, x - 2.0); return mix(d, e, x - 3.0); }";
  var VS_PTS =
    "attribute vec3 p; attribute float s; uniform mat4 mvp; uniform float size;" +
    "uniform vec2 rng; uniform float div; varying vec3 col;" + CMAP +
    "void main(){ gl_Position = mvp * vec4(p, 1.0); gl_PointSize = size;" +
    " if (s < -1.0e37) { col = vec3(0.5); } else {" +
    " col = cmap(clamp((s - rng.x) / max(rng.y - rng.x, 1e-9), 0.0, 1.0), div); } }";
  var FS_COL =
    "precision mediump float; varying vec3 col; void main(){ gl_FragColor = vec4(col, 1.0); }";
  var VS_MESH =
    "attribute vec3 p; attribute vec3 n; uniform mat4 mvp; uniform vec3 eye; varying vec3 col;" +
    "void main(){ gl_Position = mvp * vec4(p, 1.0);" +
    " float l = abs(dot(normalize(n), normalize(eye - p)));" + // headlight, two-sided
    " col = vec3(0.72, 0.70, 0.66) * (0.25 + 0.75 * l); }";
  var VS_MARK =
    "attribute vec3 p; uniform mat4 mvp; uniform float size; uniform vec3 c; varying vec3 col;" +
    "void main(){ gl_Position = mvp * vec4(p, 1.0); gl_PointSize = size; col = c; }";

  function program(vs, fs) {
    function sh(type, src) {
      var s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    }
    var pr = gl.createProgram();
    gl.attachShader(pr, sh(gl.VERTEX_SHADER, vs));
    gl.attachShader(pr, sh(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(pr);
    if (!gl.getProgramParameter(pr, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(pr));
    return pr;
  }
  function buffer(data) {
    var b = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, b);
    gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
    return b;
  }
  var prPts, prMesh, prMark;
  try {
    prPts = program(VS_PTS, FS_COL);
    prMesh = program(VS_MESH, FS_COL);
    prMark = program(VS_MARK, FS_COL);
  } catch (err) {
    api.error = "shader: " + err.message;
    measureEl.textContent = api.error;
    return;
  }
  var bPts = buffer(P);
  var height = new Float32Array(N);
  for (var i = 0; i < N; i++) height[i] = P[3 * i + 2];
  var colours = D.scalars.map(function (sc) {
    return { name: sc.name, buf: buffer(sc.data ? f32(sc.data) : height), rng: [sc.lo, sc.hi],
             div: sc.diverging ? 1 : 0, shift: sc.shift || 0 };
  });
  var bMeshP = M ? buffer(M.pos) : null, bMeshN = M ? buffer(M.nrm) : null;
  var bMark = gl.createBuffer();

  // ---- camera (z up): orbit about target
  var cam = {};
  function resetView() {
    var ext = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-3);
    cam.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    cam.dist = ext * 1.3;
    cam.yaw = -0.6;
    cam.pitch = 0.7;
    cam.ext = ext;
  }
  resetView();
  function eye() {
    var cp = Math.cos(cam.pitch);
    return [
      cam.target[0] + cam.dist * cp * Math.cos(cam.yaw),
      cam.target[1] + cam.dist * cp * Math.sin(cam.yaw),
      cam.target[2] + cam.dist * Math.sin(cam.pitch),
    ];
  }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) {
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  }
  function norm(a) {
    var l = Math.hypot(a[0], a[1], a[2]) || 1;
    return [a[0] / l, a[1] / l, a[2] / l];
  }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function basis() {
    var e = eye(), f = norm(sub(cam.target, e)), r = norm(cross(f, [0, 0, 1])), u = cross(r, f);
    return { e: e, f: f, r: r, u: u };
  }
  function mvp() { // column-major perspective * view, as a Float32Array for uniformMatrix4fv
    var B = basis(), e = B.e, f = B.f, r = B.r, u = B.u;
    var w = canvas.width, h = canvas.height, fy = 1 / Math.tan((45 * Math.PI) / 360);
    var fx = fy * h / w;
    var near = Math.max(cam.dist * 1e-3, 1e-3), far = cam.dist + cam.ext * 4;
    var A = (far + near) / (near - far), C = (2 * far * near) / (near - far);
    // view rows: r, u, -f with translation; clip = P * V
    var V = [
      [r[0], r[1], r[2], -dot(r, e)],
      [u[0], u[1], u[2], -dot(u, e)],
      [-f[0], -f[1], -f[2], dot(f, e)],
    ];
    var row0 = V[0].map(function (x) { return fx * x; });
    var row1 = V[1].map(function (x) { return fy * x; });
    var row2 = V[2].map(function (x, k) { return A * x + (k === 3 ? C : 0); });
    var row3 = V[2].map(function (x) { return -x; });
    var m = new Float32Array(16), rows = [row0, row1, row2, row3];
    for (var c = 0; c < 4; c++) for (var rr = 0; rr < 4; rr++) m[c * 4 + rr] = rows[rr][c];
    return { m: m, rows: rows, eye: e };
  }

  // ---- state and drawing
  var st = {
    colour: 0, mesh: !!M, points: N > 0, size: 2, moving: false, picks: [], lastMove: 0,
  };
  var pending = false;
  function sizeCanvas() {
    var dpr = window.devicePixelRatio || 1;
    var w = Math.max(1, Math.round(canvas.clientWidth * dpr));
    var h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  }
  function attrib(pr, name, buf, n) {
    var loc = gl.getAttribLocation(pr, name);
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, n, gl.FLOAT, false, 0, 0);
    return loc;
  }
  function draw() {
    sizeCanvas();
    var T = mvp(), dpr = window.devicePixelRatio || 1, used = [];
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(BG[0], BG[1], BG[2], 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    if (st.mesh && M) {
      gl.useProgram(prMesh);
      gl.uniformMatrix4fv(gl.getUniformLocation(prMesh, "mvp"), false, T.m);
      gl.uniform3fv(gl.getUniformLocation(prMesh, "eye"), T.eye);
      used.push(attrib(prMesh, "p", bMeshP, 3), attrib(prMesh, "n", bMeshN, 3));
      gl.drawArrays(gl.TRIANGLES, 0, M.n);
      used.forEach(function (l) { gl.disableVertexAttribArray(l); });
      used = [];
    }
    if (st.points && N > 0) {
      var cl = colours[st.colour];
      // level of detail: the coarse prefix while the camera moves, every point when still
      var n = st.moving ? levels[0] : levels[levels.length - 1];
      gl.useProgram(prPts);
      gl.uniformMatrix4fv(gl.getUniformLocation(prPts, "mvp"), false, T.m);
      gl.uniform1f(gl.getUniformLocation(prPts, "size"), (st.moving ? st.size + 1 : st.size) * dpr);
      gl.uniform2f(gl.getUniformLocation(prPts, "rng"), cl.rng[0], cl.rng[1]);
      gl.uniform1f(gl.getUniformLocation(prPts, "div"), cl.div);
      used.push(attrib(prPts, "p", bPts, 3), attrib(prPts, "s", cl.buf, 1));
      gl.drawArrays(gl.POINTS, 0, n);
      used.forEach(function (l) { gl.disableVertexAttribArray(l); });
      used = [];
    }
    if (st.picks.length) {
      var mk = new Float32Array(6);
      st.picks.forEach(function (q, k) { for (var j = 0; j < 3; j++) mk[3 * k + j] = q[j]; });
      gl.bindBuffer(gl.ARRAY_BUFFER, bMark);
      gl.bufferData(gl.ARRAY_BUFFER, mk, gl.DYNAMIC_DRAW);
      gl.disable(gl.DEPTH_TEST);
      gl.useProgram(prMark);
      gl.uniformMatrix4fv(gl.getUniformLocation(prMark, "mvp"), false, T.m);
      gl.uniform1f(gl.getUniformLocation(prMark, "size"), 11 * dpr);
      gl.uniform3f(gl.getUniformLocation(prMark, "c"), 1.0, 0.2, 0.8);
      var l = attrib(prMark, "p", bMark, 3);
      if (st.picks.length === 2) gl.drawArrays(gl.LINES, 0, 2);
      gl.drawArrays(gl.POINTS, 0, st.picks.length);
      gl.disableVertexAttribArray(l);
    }
  }
  function frame() {
    pending = false;
    if (st.moving && performance.now() - st.lastMove > 150 && !drag) {
      st.moving = false;
    }
    draw();
    if (st.moving) request();
  }
  function request() {
    if (!pending) { pending = true; requestAnimationFrame(frame); }
  }
  function moved() { st.moving = true; st.lastMove = performance.now(); request(); }

  // ---- picking (CPU projection of the decimated points)
  function projectRel(q, T) { // -> [css x, css y, depth w] relative to the canvas, or null
    var R = T.rows, v = [0, 0, 0, 0];
    for (var k = 0; k < 4; k++) v[k] = R[k][0] * q[0] + R[k][1] * q[1] + R[k][2] * q[2] + R[k][3];
    if (v[3] <= 0) return null;
    var x = v[0] / v[3], y = v[1] / v[3];
    return [((x + 1) / 2) * canvas.clientWidth, ((1 - y) / 2) * canvas.clientHeight, v[3]];
  }
  function worldOf(q) { return [O[0] + q[0], O[1] + q[1], O[2] + q[2]]; }
  function fmt(q) { return q.map(function (x) { return x.toFixed(3); }).join(", "); }
  function addPick(i) {
    if (st.picks.length >= 2) st.picks = [];
    var q = [P[3 * i], P[3 * i + 1], P[3 * i + 2]];
    st.picks.push(q);
    pickEl.textContent = "picked " + fmt(worldOf(q)) + " m";
    if (st.picks.length === 2) {
      measureEl.textContent = api.distance().toFixed(3) + " m";
    } else {
      measureEl.textContent = "pick a second point";
    }
    request();
    return worldOf(q);
  }
  api.pickScreen = function (px, py) { // CSS pixels from the canvas' top left corner
    if (!st.points || N === 0) return null;
    var T = mvp(), rad = 8, best = -1, bestD = Infinity, cands = [];
    var W = canvas.clientWidth, H = canvas.clientHeight, R = T.rows;
    var r0 = R[0], r1 = R[1], r3 = R[3];
    for (var i = 0; i < N; i++) { // projectRel inlined: no allocation per point
      var x = P[3 * i], y = P[3 * i + 1], z = P[3 * i + 2];
      var w = r3[0] * x + r3[1] * y + r3[2] * z + r3[3];
      if (w <= 0) continue;
      var sx = ((r0[0] * x + r0[1] * y + r0[2] * z + r0[3]) / w + 1) * 0.5 * W;
      var sy = (1 - (r1[0] * x + r1[1] * y + r1[2] * z + r1[3]) / w) * 0.5 * H;
      var d = Math.hypot(sx - px, sy - py);
      if (d <= rad) cands.push([i, d, w]);
    }
    if (!cands.length) return null;
    // visible: of the points under the cursor, keep those near the front-most one
    var front = Math.min.apply(null, cands.map(function (c) { return c[2]; }));
    var tol = Math.max(0.02 * front, 0.05);
    cands.forEach(function (c) {
      if (c[2] <= front + tol && c[1] < bestD) { bestD = c[1]; best = c[0]; }
    });
    return addPick(best);
  };
  api.pickWorld = function (x, y, z) { // grid coordinates (m): the nearest point in 3D
    if (N === 0) return null;
    var q = [x - O[0], y - O[1], z - O[2]], best = 0, bestD = Infinity;
    for (var i = 0; i < N; i++) {
      var dx = P[3 * i] - q[0], dy = P[3 * i + 1] - q[1], dz = P[3 * i + 2] - q[2];
      var d = dx * dx + dy * dy + dz * dz;
      if (d < bestD) { bestD = d; best = i; }
    }
    return addPick(best);
  };
  api.distance = function () {
    if (st.picks.length < 2) return null;
    var a = st.picks[0], b = st.picks[1];
    return Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
  };
  api.picks = function () { return st.picks.map(worldOf); };
  api.project = function (x, y, z) { // grid coordinates -> page (client) pixels, or null
    var s = projectRel([x - O[0], y - O[1], z - O[2]], mvp());
    if (!s) return null;
    var r = canvas.getBoundingClientRect();
    return { x: r.left + s[0], y: r.top + s[1] };
  };
  api.nonBlankFraction = function () {
    draw();
    var w = canvas.width, h = canvas.height, px = new Uint8Array(w * h * 4), n = 0;
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    var bg = BG.map(function (c) { return Math.round(c * 255); });
    for (var i = 0; i < w * h; i++) {
      if (Math.abs(px[4 * i] - bg[0]) + Math.abs(px[4 * i + 1] - bg[1]) +
          Math.abs(px[4 * i + 2] - bg[2]) > 6) n++;
    }
    return n / (w * h);
  };
  api.render = function () { st.moving = false; draw(); };
  api.setColour = function (name) {
    for (var k = 0; k < colours.length; k++) if (colours[k].name === name) st.colour = k;
    request();
  };
  api.setMesh = function (on) { st.mesh = !!on && !!M; request(); };
  api.origin = O;
  api.count = N;

  // ---- mouse
  var drag = null;
  canvas.addEventListener("contextmenu", function (ev) { ev.preventDefault(); });
  canvas.addEventListener("mousedown", function (ev) {
    drag = { x: ev.clientX, y: ev.clientY, x0: ev.clientX, y0: ev.clientY,
             pan: ev.button === 2 || ev.shiftKey, far: false };
    ev.preventDefault();
  });
  window.addEventListener("mousemove", function (ev) {
    if (!drag) return;
    var dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
    drag.x = ev.clientX;
    drag.y = ev.clientY;
    if (Math.hypot(ev.clientX - drag.x0, ev.clientY - drag.y0) > 3) drag.far = true;
    if (!drag.far) return;
    if (drag.pan) {
      var B = basis(), k = (cam.dist * 2 * Math.tan((45 * Math.PI) / 360)) / canvas.clientHeight;
      for (var j = 0; j < 3; j++) cam.target[j] += (-dx * B.r[j] + dy * B.u[j]) * k;
    } else {
      cam.yaw -= dx * 0.008;
      cam.pitch = Math.max(-1.55, Math.min(1.55, cam.pitch + dy * 0.008));
    }
    moved();
  });
  window.addEventListener("mouseup", function (ev) {
    if (!drag) return;
    var click = !drag.far && ev.button === 0;
    drag = null;
    if (click) {
      var r = canvas.getBoundingClientRect();
      api.pickScreen(ev.clientX - r.left, ev.clientY - r.top);
    }
    moved();
  });
  canvas.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    cam.dist *= Math.exp(Math.max(-1, Math.min(1, ev.deltaY * 0.001)));
    cam.dist = Math.max(cam.ext * 1e-3, Math.min(cam.ext * 20, cam.dist));
    moved();
  }, { passive: false });

  // ---- controls
  var sel = root.querySelector(".muqi-colour");
  colours.forEach(function (c, k) {
    var o = document.createElement("option");
    o.value = String(k);
    o.textContent = c.name;
    sel.appendChild(o);
  });
  var legend = root.querySelector(".muqi-legend");
  function showLegend() {
    var c = colours[st.colour];
    legend.textContent = c.name + ": " + (c.rng[0] + c.shift).toFixed(3) + " \u2026 " +
      (c.rng[1] + c.shift).toFixed(3);
  }
  sel.addEventListener("change", function () { st.colour = +sel.value; showLegend(); request(); });
  var meshBox = root.querySelector(".muqi-mesh");
  meshBox.checked = st.mesh;
  meshBox.disabled = !M;
  meshBox.addEventListener("change", function () { api.setMesh(meshBox.checked); });
  var ptsBox = root.querySelector(".muqi-points");
  ptsBox.checked = st.points;
  ptsBox.addEventListener("change", function () { st.points = ptsBox.checked && N > 0; request(); });
  var sizeIn = root.querySelector(".muqi-size");
  sizeIn.addEventListener("input", function () { st.size = +sizeIn.value; request(); });
  root.querySelector(".muqi-reset").addEventListener("click", function () {
    resetView();
    st.picks = [];
    measureEl.textContent = "click two points to measure";
    request();
  });
  window.addEventListener("resize", request);
  showLegend();
  draw();
  api.ready = true;
})();
