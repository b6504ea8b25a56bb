(function () {
  'use strict';
  function arr(s, T) {
    var bin = atob(s), u = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
    return new T(u.buffer);
  }
  var data = JSON.parse(document.getElementById('sb-viewer-data').textContent);
  var geometry = {};
  function shape(id) {
    if (!geometry[id]) geometry[id] = {v: arr(data.shapes[id].v, Float32Array), f: arr(data.shapes[id].f, Uint32Array)};
    return geometry[id];
  }
  document.querySelectorAll('.sb-viewer').forEach(function (box) {
    var scenes = data.views[box.getAttribute('data-key')] || [];
    var canvas = box.querySelector('canvas'), select = box.querySelector('select');
    var ctx = canvas.getContext('2d');
    var st = {yaw: 0, pitch: 0, zoom: 1}, cur = null;
    scenes.forEach(function (s, i) {
      var o = document.createElement('option'); o.value = i; o.textContent = s.title;
      select.appendChild(o);
    });
    function load(i) {
      var s = scenes[i];
      var meshes = s.meshes.map(function (m) {
        var g = shape(m.shape), n = g.v.length / 3, v = new Float32Array(g.v.length), c;
        for (var k = 0; k < g.v.length; k++) v[k] = g.v[k] + m.offset[k % 3];
        if (m.c) { c = arr(m.c, Uint8Array); } else {
          c = new Uint8Array(3 * n);
          for (var q = 0; q < 3 * n; q++) c[q] = m.rgb[q % 3];
        }
        return {v: v, f: g.f, c: c};
      });
      var lines = s.lines ? {a: arr(s.lines.a, Float32Array), c: arr(s.lines.c, Uint8Array)} : null;
      var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
      meshes.forEach(function (m) {
        for (var k = 0; k < m.v.length; k++) {
          var d = k % 3; if (m.v[k] < lo[d]) lo[d] = m.v[k]; if (m.v[k] > hi[d]) hi[d] = m.v[k];
        }
      });
      var centre = [0, 1, 2].map(function (d) { return (lo[d] + hi[d]) / 2; });
      var radius = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2 || 1;
      cur = {meshes: meshes, lines: lines, centre: centre, radius: radius, up: s.up, yaw: s.yaw || 0};
      st = {yaw: cur.yaw, pitch: 0, zoom: 1};
      draw();
    }
    function rot(p) {  // world -> view (x right, y up, z to the viewer)
      var x = p[0], y = p[1], z = p[2];
      if (cur.up === 'z') { var t = y; y = z; z = -t; }
      var cy = Math.cos(st.yaw), sy = Math.sin(st.yaw), cp = Math.cos(st.pitch), sp = Math.sin(st.pitch);
      var x1 = cy * x + sy * z, z1 = -sy * x + cy * z;
      return [x1, cp * y - sp * z1, sp * y + cp * z1];
    }
    function draw() {
      var w = canvas.clientWidth || 800, h = canvas.clientHeight || 460, dpr = window.devicePixelRatio || 1;
      if (canvas.width !== Math.round(w * dpr)) { canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr); }
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.clearRect(0, 0, w, h);
      if (!cur) return;
      var s = st.zoom * 0.45 * Math.min(w, h) / cur.radius, c = cur.centre;
      function view(v, i) {
        var p = rot([v[3 * i] - c[0], v[3 * i + 1] - c[1], v[3 * i + 2] - c[2]]);
        return [w / 2 + s * p[0], h / 2 - s * p[1], p[2]];
      }
      var tris = [];
      cur.meshes.forEach(function (m) {
        var n = m.v.length / 3, P = new Array(n);
        for (var i = 0; i < n; i++) P[i] = view(m.v, i);
        for (var t = 0; t < m.f.length; t += 3) {
          var a = P[m.f[t]], b = P[m.f[t + 1]], d = P[m.f[t + 2]];
          var ux = b[0] - a[0], uy = b[1] - a[1], uz = b[2] - a[2], vx = d[0] - a[0], vy = d[1] - a[1], vz = d[2] - a[2];
          var nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
          var len = Math.sqrt(nx * nx + ny * ny + nz * nz) || 1;
          var shade = 0.35 + 0.65 * Math.abs(nz / len);
          var r = 0, g = 0, bl = 0;
          for (var q = 0; q < 3; q++) { var vi = m.f[t + q]; r += m.c[3 * vi]; g += m.c[3 * vi + 1]; bl += m.c[3 * vi + 2]; }
          tris.push([(a[2] + b[2] + d[2]) / 3, a, b, d,
                     'rgb(' + Math.round(shade * r / 3) + ',' + Math.round(shade * g / 3) + ',' + Math.round(shade * bl / 3) + ')']);
        }
      });
      tris.sort(function (p, q) { return p[0] - q[0]; });
      for (var j = 0; j < tris.length; j++) {
        var T = tris[j];
        ctx.beginPath(); ctx.moveTo(T[1][0], T[1][1]); ctx.lineTo(T[2][0], T[2][1]); ctx.lineTo(T[3][0], T[3][1]);
        ctx.closePath(); ctx.fillStyle = T[4]; ctx.strokeStyle = T[4]; ctx.lineWidth = 0.5; ctx.fill(); ctx.stroke();
      }
      if (cur.lines) {
        var L = cur.lines, nl = L.a.length / 6;
        ctx.lineWidth = 1;
        for (var e = 0; e < nl; e++) {
          var p0 = view(L.a, 2 * e), p1 = view(L.a, 2 * e + 1);
          ctx.strokeStyle = 'rgb(' + L.c[3 * e] + ',' + L.c[3 * e + 1] + ',' + L.c[3 * e + 2] + ')';
          ctx.beginPath(); ctx.moveTo(p0[0], p0[1]); ctx.lineTo(p1[0], p1[1]); ctx.stroke();
        }
      }
      canvas.setAttribute('data-faces', String(tris.length));
    }
    var drag = null;
    canvas.addEventListener('pointerdown', function (ev) { drag = [ev.clientX, ev.clientY]; canvas.setPointerCapture(ev.pointerId); });
    canvas.addEventListener('pointerup', function () { drag = null; });
    canvas.addEventListener('pointermove', function (ev) {
      if (!drag) return;
      st.yaw += 0.01 * (ev.clientX - drag[0]); st.pitch += 0.01 * (ev.clientY - drag[1]);
      st.pitch = Math.max(-1.5, Math.min(1.5, st.pitch)); drag = [ev.clientX, ev.clientY]; draw();
    });
    canvas.addEventListener('wheel', function (ev) { ev.preventDefault(); st.zoom *= Math.exp(-0.001 * ev.deltaY); draw(); }, {passive: false});
    canvas.addEventListener('dblclick', function () { st = {yaw: cur ? cur.yaw : 0, pitch: 0, zoom: 1}; draw(); });
    select.addEventListener('change', function () { load(+select.value); });
    window.addEventListener('resize', draw);
    if (scenes.length) load(0);
    // self-check for tests and readers: how many pixels the first frame painted
    var img = ctx.getImageData(0, 0, canvas.width, canvas.height).data, painted = 0;
    for (var i = 3; i < img.length; i += 4) if (img[i] > 0) painted++;
    canvas.setAttribute('data-painted', String(painted));
  });
})();
