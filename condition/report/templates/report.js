(function () {
  "use strict";
  var D = window.HOICAP_REPORT;
  var status = document.getElementById("viewer-status");
  function decode(b64) {
    var s = atob(b64), a = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);
    return a;
  }
  function ready(msg) {
    status.textContent = msg;
    document.body.setAttribute("data-report-ready", "1");
    document.title = D.readyTitle;
  }
  var canvas = document.getElementById("viewer");
  if (!D || !D.frames.length) { canvas.style.display = "none"; ready("no frame has points: nothing to view"); return; }
  var ctx = canvas.getContext("2d");
  var W = canvas.width, H = canvas.height;
  var img = ctx.createImageData(W, H), buf32 = new Uint32Array(img.data.buffer), zbuf = new Float32Array(W * H);
  var pal = D.palette, frames = D.frames.map(function (f) {
    var xyz = new Float32Array(decode(f.xyz).buffer), rgb = decode(f.rgb), lab = decode(f.labels);
    var c = [0, 0, 0];
    for (var i = 0; i < f.n; i++) { c[0] += xyz[3 * i]; c[1] += xyz[3 * i + 1]; c[2] += xyz[3 * i + 2]; }
    c = c.map(function (v) { return v / Math.max(f.n, 1); });
    var r = 0;
    for (i = 0; i < f.n; i++) {
      var dx = xyz[3 * i] - c[0], dy = xyz[3 * i + 1] - c[1], dz = xyz[3 * i + 2] - c[2];
      r = Math.max(r, Math.sqrt(dx * dx + dy * dy + dz * dz));
    }
    return {f: f, xyz: xyz, rgb: rgb, lab: lab, center: c, radius: r || 1};
  });
  var cur = 0, mode = "rgb", view = null, background = true;
  function matmul(a, b) {
    var o = [];
    for (var i = 0; i < 3; i++) for (var j = 0; j < 3; j++)
      o.push(a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]);
    return o;
  }
  function rotX(t) { var c = Math.cos(t), s = Math.sin(t); return [1, 0, 0, 0, c, -s, 0, s, c]; }
  function rotY(t) { var c = Math.cos(t), s = Math.sin(t); return [c, 0, s, 0, 1, 0, -s, 0, c]; }
  function resetView() {
    // start exactly at the frame's camera (OpenCV axes: x right, y down, z forward), orbiting the centroid:
    // x_view = R (p - c) + pan + [0, 0, dist], which is cam_from_world p when R = R0 and pan, dist = R0 c + t0
    var F = frames[cur], T = F.f.cam_from_world, c = F.center, R0, pan = [0, 0], dist = 3 * F.radius;
    if (T) {
      R0 = [T[0][0], T[0][1], T[0][2], T[1][0], T[1][1], T[1][2], T[2][0], T[2][1], T[2][2]];
      var q = [0, 1, 2].map(function (r) { return R0[3 * r] * c[0] + R0[3 * r + 1] * c[1] + R0[3 * r + 2] * c[2] +
                                                  T[r][3]; });
      if (q[2] > 0) { pan = [q[0], q[1]]; dist = q[2]; }
    } else { R0 = [1, 0, 0, 0, 1, 0, 0, 0, 1]; }
    view = {R0: R0, yaw: 0, pitch: 0, dist: dist, pan: pan};
  }
  function draw() {
    var F = frames[cur], n = F.f.n, xyz = F.xyz, c = F.center;
    var R = matmul(matmul(rotX(view.pitch), rotY(view.yaw)), view.R0);
    var sc = W / D.imageSize[0], f = D.focal * sc, cx = D.principal[0] * sc, cy = D.principal[1] * sc;
    var near = 1e-3 * view.dist;
    buf32.fill(0xff111111);
    zbuf.fill(Infinity);
    var drawn = 0, s = D.pointSize;
    for (var i = 0; i < n; i++) {
      if (!background && F.lab[i] === 0) continue;
      var x = xyz[3 * i] - c[0], y = xyz[3 * i + 1] - c[1], z = xyz[3 * i + 2] - c[2];
      var X = R[0] * x + R[1] * y + R[2] * z + view.pan[0], Y = R[3] * x + R[4] * y + R[5] * z + view.pan[1];
      var Z = R[6] * x + R[7] * y + R[8] * z + view.dist;
      if (Z < near) continue;
      var u = Math.round(f * X / Z + cx), v = Math.round(f * Y / Z + cy);
      if (u < 0 || v < 0 || u >= W - s || v >= H - s) continue;
      var r, g, b;
      if (mode === "rgb") { r = F.rgb[3 * i]; g = F.rgb[3 * i + 1]; b = F.rgb[3 * i + 2]; }
      else { var p = pal[F.lab[i]]; r = p[0]; g = p[1]; b = p[2]; }
      var col = (0xff << 24) | (b << 16) | (g << 8) | r;
      for (var dv = 0; dv < s; dv++) for (var du = 0; du < s; du++) {
        var k = (v + dv) * W + u + du;
        if (Z < zbuf[k]) { zbuf[k] = Z; buf32[k] = col; }
      }
      drawn++;
    }
    ctx.putImageData(img, 0, 0);
    return drawn;
  }
  function redraw() {
    var drawn = draw(), F = frames[cur].f;
    status.textContent = "frame " + F.name + ": " + drawn + " of " + F.n + " points drawn (" + F.total +
      " in the frame)";
    return drawn;
  }
  var sel = document.getElementById("viewer-frame");
  frames.forEach(function (F, k) {
    var o = document.createElement("option");
    o.value = k; o.textContent = F.f.name + " (" + F.f.total + " points)";
    sel.appendChild(o);
  });
  sel.onchange = function () { cur = +sel.value; resetView(); redraw(); };
  document.getElementById("viewer-color").onchange = function (e) { mode = e.target.value; redraw(); };
  document.getElementById("viewer-bg").onchange = function (e) { background = e.target.checked; redraw(); };
  document.getElementById("viewer-reset").onclick = function () { resetView(); redraw(); };
  var drag = null;
  canvas.addEventListener("mousedown", function (e) {
    drag = {x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2}; e.preventDefault();
  });
  canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  window.addEventListener("mouseup", function () { drag = null; });
  window.addEventListener("mousemove", function (e) {
    if (!drag) return;
    var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      var k = view.dist / (D.focal * W / D.imageSize[0]);
      view.pan[0] += dx * k; view.pan[1] += dy * k;
    } else {
      view.yaw -= dx * 0.01;
      view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + dy * 0.01));
    }
    redraw();
  });
  canvas.addEventListener("wheel", function (e) {
    view.dist *= Math.exp(e.deltaY * 0.001); e.preventDefault(); redraw();
  }, {passive: false});
  resetView();
  // an initial view from the URL: report.html#frame=2&yaw=0.8&pitch=0.3&zoom=1.5&color=label
  var h = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var p = kv.split("="); if (p[0]) h[p[0]] = decodeURIComponent(p[1] || "");
  });
  if (h.frame && +h.frame < frames.length) { cur = +h.frame; sel.value = String(cur); resetView(); }
  if (h.color === "label" || h.color === "rgb") {
    mode = h.color; document.getElementById("viewer-color").value = mode;
  }
  if (h.yaw) view.yaw = +h.yaw || 0;
  if (h.pitch) view.pitch = +h.pitch || 0;
  if (h.zoom) view.dist /= (+h.zoom || 1);
  var drawn = redraw();
  ready(status.textContent);
  status.setAttribute("data-drawn", String(drawn));
})();
