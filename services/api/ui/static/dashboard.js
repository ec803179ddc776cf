/* Placeit dashboard: the little script behind the server-rendered pages.
 *
 * No framework and no build step. Each page's data comes from the JSON block
 * #page-data; the page's name is <body data-page>. Requests go to /ui/api/..., the
 * REST API's own routes served with the dashboard's cookie, so their answers and
 * errors are the API's: {"error": {"code", "message", "field", "details"}}.
 */
(function () {
  "use strict";

  var data = {};
  try {
    data = JSON.parse(document.getElementById("page-data").textContent || "{}");
  } catch (e) {
    data = {};
  }
  var page = document.body.getAttribute("data-page");
  var SVG = "http://www.w3.org/2000/svg";

  // ------------------------------------------------------------------ helpers

  function $(id) {
    return document.getElementById(id);
  }

  function fmtInt(n) {
    if (n === null || n === undefined) return "–";
    return String(Math.round(n)).replace(/\B(?=(\d{3})+(?!\d))/g, "\u202f");
  }

  function fmtPct(v, digits) {
    if (v === null || v === undefined) return "–";
    return (100 * v).toFixed(digits === undefined ? 1 : digits) + " %";
  }

  function fmtDuration(s) {
    if (s === null || s === undefined) return "–";
    s = Math.max(Math.round(s), 0);
    var pad = function (x) { return (x < 10 ? "0" : "") + x; };
    if (s >= 3600) return Math.floor(s / 3600) + " h " + pad(Math.floor((s % 3600) / 60)) + " min";
    if (s >= 60) return Math.floor(s / 60) + " min " + pad(s % 60) + " s";
    return s + " s";
  }

  function fmtWhen(iso) {
    if (!iso) return "–";
    var d = new Date(iso);
    if (isNaN(d.getTime())) return iso;
    return d.toISOString().replace("T", " ").replace(/\.\d+Z$/, " UTC").replace(/Z$/, " UTC");
  }

  function setText(el, text) {
    if (el && el.textContent !== text) el.textContent = text;
  }

  function show(el, visible) {
    if (el) el.classList.toggle("hidden", !visible);
  }

  /* fetch() returning {ok, status, body}; body is the parsed JSON (or null). */
  function call(method, url, options) {
    options = options || {};
    var init = { method: method, credentials: "same-origin", headers: options.headers || {} };
    if (options.json !== undefined) {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(options.json);
    } else if (options.form !== undefined) {
      init.body = options.form;
    }
    return fetch(url, init).then(function (response) {
      return response.text().then(function (text) {
        var body = null;
        try {
          body = text ? JSON.parse(text) : null;
        } catch (e) {
          body = { error: { code: "http_" + response.status, message: text.slice(0, 300) } };
        }
        return { ok: response.ok, status: response.status, body: body };
      });
    }, function (err) {
      return { ok: false, status: 0, body: { error: { code: "network_error", message: String(err) } } };
    });
  }

  function errorOf(result) {
    var e = (result.body && result.body.error) || {};
    return {
      status: result.status,
      code: e.code || "http_" + result.status,
      message: e.message || "the request failed",
      field: e.field || null,
      details: e.details || [],
    };
  }

  function newKey() {
    if (window.crypto && window.crypto.randomUUID) return window.crypto.randomUUID();
    var bytes = new Uint8Array(16);
    window.crypto.getRandomValues(bytes);
    return Array.prototype.map.call(bytes, function (b) { return (b + 256).toString(16).slice(1); }).join("");
  }

  // ------------------------------------------------------------ coverage curve

  function niceStep(max, ticks) {
    var raw = max / ticks;
    var mag = Math.pow(10, Math.floor(Math.log10(raw)));
    var norm = raw / mag;
    var step = norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10;
    return step * mag;
  }

  function el(name, attrs, text) {
    var node = document.createElementNS(SVG, name);
    Object.keys(attrs).forEach(function (k) { node.setAttribute(k, attrs[k]); });
    if (text !== undefined) node.textContent = text;
    return node;
  }

  /* Draws coverage (0..1) against evaluations as a step line; points: [[x, y], ...]. */
  function drawCurve(svg, points, xmax) {
    var W = 640, H = 260, L = 64, R = 16, T = 12, B = 40;
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    xmax = Math.max(xmax || 1, 1);
    var ymaxData = 0;
    points.forEach(function (p) { ymaxData = Math.max(ymaxData, p[1]); });
    var ymax = ymaxData > 0 ? ymaxData * 1.15 : 0.01;
    var ystep = niceStep(ymax, 4), xstep = niceStep(xmax, 5);
    ymax = Math.ceil(ymax / ystep) * ystep;
    var sx = function (x) { return L + (W - L - R) * (x / xmax); };
    var sy = function (y) { return H - B - (H - T - B) * (y / ymax); };
    var axes = el("g", { "class": "axes" });
    for (var y = 0; y <= ymax + 1e-12; y += ystep) {
      axes.appendChild(el("line", { x1: L, x2: W - R, y1: sy(y), y2: sy(y), "class": "grid" }));
      var digits = ystep * 100 >= 1 ? 0 : ystep * 100 >= 0.1 ? 1 : 2;
      axes.appendChild(el("text", { x: L - 6, y: sy(y) + 4, "text-anchor": "end" }, (100 * y).toFixed(digits) + "%"));
    }
    for (var x = 0; x <= xmax + 1e-9; x += xstep) {
      axes.appendChild(el("line", { x1: sx(x), x2: sx(x), y1: H - B, y2: H - B + 4, "class": "tick" }));
      axes.appendChild(el("text", { x: sx(x), y: H - B + 18, "text-anchor": "middle" }, fmtInt(x)));
    }
    axes.appendChild(el("line", { x1: L, x2: W - R, y1: H - B, y2: H - B, "class": "axis" }));
    axes.appendChild(el("line", { x1: L, x2: L, y1: T, y2: H - B, "class": "axis" }));
    axes.appendChild(el("text", { x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle", "class": "label" }, "evaluations"));
    svg.appendChild(axes);
    if (points.length) {
      var d = "M" + sx(points[0][0]).toFixed(1) + "," + sy(points[0][1]).toFixed(1);
      for (var i = 1; i < points.length; i++) {
        d += " H" + sx(points[i][0]).toFixed(1) + " V" + sy(points[i][1]).toFixed(1);
      }
      svg.appendChild(el("path", { d: d, "class": "line" }));
      var last = points[points.length - 1];
      svg.appendChild(el("circle", { cx: sx(last[0]), cy: sy(last[1]), r: 3.5, "class": "dot" }));
    }
    svg.setAttribute("data-points", String(points.length));
  }

  // --------------------------------------------------------------------- jobs

  function updateRow(row, job) {
    var bar = row.querySelector("[data-field=bar]");
    if (bar) { bar.max = job.budget; bar.value = job.evaluations; }
    setText(row.querySelector("[data-field=evaluations]"), fmtInt(job.evaluations));
    setText(row.querySelector("[data-field=stage]"), job.status === "running" && job.stage ? " · " + job.stage : "");
    setText(row.querySelector("[data-field=coverage]"), fmtPct(job.coverage, 2));
    var badge = row.querySelector("[data-field=status]");
    if (badge) {
      badge.className = "badge status-" + job.status;
      setText(badge, job.status + (job.cancel_requested && (job.status === "queued" || job.status === "running") ? " (cancelling)" : ""));
    }
  }

  function jobsPage() {
    var filter = document.querySelector("[data-autosubmit]");
    if (filter) filter.addEventListener("change", function () { filter.form.submit(); });
    var live = (data.live || []).slice();
    if (!live.length || !data.list) return;
    var params = new URLSearchParams();
    Object.keys(data.query || {}).forEach(function (k) { params.set(k, data.query[k]); });
    var timer = null;
    function poll() {
      if (document.hidden) { timer = setTimeout(poll, 3000); return; }
      call("GET", data.list + "?" + params.toString()).then(function (result) {
        if (!result.ok || !result.body) return;
        var still = 0;
        result.body.items.forEach(function (job) {
          var row = document.querySelector('tr[data-job="' + job.id + '"]');
          if (row) updateRow(row, job);
          if (job.status === "queued" || job.status === "running") still += 1;
        });
        if (still) timer = setTimeout(poll, 3000);
      });
    }
    timer = setTimeout(poll, 1500);
    window.addEventListener("beforeunload", function () { if (timer) clearTimeout(timer); });
  }

  // ---------------------------------------------------------------------- job

  function jobPage() {
    var job = data.job;
    if (!job) return;
    var svg = $("curve");
    var storeKey = "placeit-curve-" + job.id;
    var points = [];
    var xmax = job.budget;
    if (data.report_curve && data.report_curve.evaluations && data.report_curve.evaluations.length) {
      var ev = data.report_curve.evaluations, cov = data.report_curve.coverage;
      points = [[0, 0]];
      for (var i = 0; i < ev.length; i++) points.push([ev[i], cov[i]]);
      xmax = Math.max(ev[ev.length - 1], 1);
    } else {
      try { points = JSON.parse(sessionStorage.getItem(storeKey) || "[]"); } catch (e) { points = []; }
      if (!points.length) points = [[0, 0]];
      addPoint(job);
    }
    drawCurve(svg, points, xmax);

    function addPoint(j) {
      if (j.coverage === null || j.coverage === undefined || data.report_curve) return false;
      var last = points[points.length - 1];
      if (last && last[0] === j.evaluations && last[1] === j.coverage) return false;
      if (last && j.evaluations < last[0]) points = [[0, 0]];
      points.push([j.evaluations, j.coverage]);
      try { sessionStorage.setItem(storeKey, JSON.stringify(points.slice(-2000))); } catch (e) { /* full */ }
      return true;
    }

    function update(j) {
      job = j;
      var counter = $("evaluations");
      setText(counter, fmtInt(j.evaluations));
      counter.setAttribute("data-value", String(j.evaluations));
      setText($("budget"), fmtInt(j.budget));
      var bar = $("bar");
      bar.max = j.budget;
      bar.value = j.evaluations;
      setText($("stage"), j.stage || j.status);
      setText($("coverage"), fmtPct(j.coverage, 2));
      setText($("eta"), fmtDuration(j.eta_seconds));
      setText($("attempts"), j.attempts + " / " + j.max_attempts);
      setText($("started"), fmtWhen(j.started_at));
      setText($("finished"), fmtWhen(j.finished_at));
      setText($("updated"), fmtWhen(j.updated_at));
      var badge = document.querySelector("#job-status .badge");
      if (badge) {
        badge.className = "badge status-" + j.status;
        setText(badge, j.status + (j.cancel_requested && (j.status === "queued" || j.status === "running") ? " (cancelling)" : ""));
      }
      var err = $("last-error");
      setText(err, j.last_error || "");
      show(err, !!j.last_error);
      if (j.dataset_id) {
        var a = $("dataset-anchor");
        a.href = "/ui/datasets/" + j.dataset_id;
        setText(a, j.dataset_id);
        show($("dataset-link"), true);
      }
      if (addPoint(j)) drawCurve(svg, points, j.budget);
    }

    var cancel = $("cancel");
    if (cancel) {
      cancel.addEventListener("click", function () {
        cancel.disabled = true;
        call("POST", data.cancel).then(function (result) {
          if (result.ok) { update(result.body); return; }
          var e = errorOf(result);
          var err = $("last-error");
          setText(err, e.code + ": " + e.message);
          show(err, true);
          cancel.disabled = false;
        });
      });
    }

    if (job.status !== "queued" && job.status !== "running") return;
    if (!window.EventSource) return;
    var liveBadge = $("live");
    var source = new EventSource(data.events);
    source.addEventListener("open", function () {
      liveBadge.classList.remove("stale");
      setText(liveBadge, "● live");
    });
    source.addEventListener("progress", function (e) {
      try { update(JSON.parse(e.data)); } catch (err) { /* a malformed event: wait for the next */ }
    });
    source.addEventListener("end", function () {
      source.close();
      setText(liveBadge, "finished");
      call("GET", data.state).then(function (result) {
        if (result.ok) update(result.body);
        try { sessionStorage.removeItem(storeKey); } catch (e) { /* ignore */ }
        // The finished page has the dataset link and the report's coverage curve.
        setTimeout(function () { window.location.reload(); }, 800);
      });
    });
    source.addEventListener("error", function (e) {
      if (e.data) {
        var info = {};
        try { info = JSON.parse(e.data); } catch (err) { info = {}; }
        if (info.reconnect === false) {
          source.close();
          setText(liveBadge, "stopped: " + (info.message || info.code || "error"));
          liveBadge.classList.add("stale");
        }
        return;
      }
      if (source.readyState === EventSource.CLOSED) {
        setText(liveBadge, "disconnected — reload the page");
      } else {
        setText(liveBadge, "reconnecting…");
      }
      liveBadge.classList.add("stale");
    });
  }

  // ------------------------------------------------------------------ new job

  var FIELD_INPUTS = {
    scenario: "scenario", scenario_id: "scenario_id", method: "method", budget: "budget",
    seed: "seed", "dr.trials": "dr-trials", dr: "dr-trials", placements: "placements",
    report: "report", file: "mesh-file", scale: "mesh-scale", "object.scale": "mesh-scale",
    "object.mass": "mass", "support.builtin": "support", name: "scenario-name",
  };

  function newJobPage() {
    var form = $("job-form");
    if (!form) return;
    var idempotencyKey = newKey();
    var uploaded = null; // {file, scale, mesh}: the last mesh uploaded
    var made = null; // {key, scenario}: the last scenario created from it

    function source() {
      var checked = form.querySelector("input[name=source]:checked");
      return checked ? checked.value : "builtin";
    }

    function toggle() {
      var current = source();
      form.querySelectorAll("[data-source]").forEach(function (div) {
        show(div, div.getAttribute("data-source") === current);
      });
      preview();
    }

    function intOrRaw(value) {
      var text = String(value).trim();
      var n = Number(text);
      return text !== "" && Number.isInteger(n) ? n : text;
    }

    function jobBody() {
      var body = {
        method: $("method").value,
        budget: intOrRaw($("budget").value),
        seed: intOrRaw($("seed").value),
        placements: $("placements").value,
        report: $("report").checked,
      };
      if ($("qdgp").checked) body.qdgp = {};
      var trials = $("dr-trials").value;
      if (String(trials).trim() !== "") body.dr = { trials: intOrRaw(trials) };
      var current = source();
      if (current === "builtin") body.scenario = $("scenario").value;
      if (current === "saved") body.scenario_id = $("scenario_id").value;
      if (current === "upload") body.scenario_id = "(the scenario made from your mesh)";
      var text = $("advanced").value.trim();
      if (text) {
        var extra = JSON.parse(text);
        if (extra === null || typeof extra !== "object" || Array.isArray(extra)) {
          throw new SyntaxError("the options must be a JSON object, e.g. {\"search\": {\"batch_size\": 100}}");
        }
        Object.keys(extra).forEach(function (k) { body[k] = extra[k]; });
      }
      return body;
    }

    function preview() {
      var out = $("request-preview");
      try {
        setText(out, "POST /v1/jobs\n" + JSON.stringify(jobBody(), null, 2));
      } catch (e) {
        setText(out, "(the JSON options are not valid: " + e.message + ")");
      }
    }

    function clearErrors() {
      show($("form-error"), false);
      form.querySelectorAll(".invalid").forEach(function (n) {
        n.classList.remove("invalid");
        n.removeAttribute("aria-invalid");
      });
    }

    function showError(step, e) {
      var box = $("form-error");
      while (box.firstChild) box.removeChild(box.firstChild);
      var head = document.createElement("p");
      var strong = document.createElement("b");
      strong.textContent = step + " refused (" + (e.status || "no answer") + " " + e.code + ")";
      head.appendChild(strong);
      head.appendChild(document.createTextNode(": " + e.message));
      box.appendChild(head);
      if (e.details && e.details.length > 1) {
        var list = document.createElement("ul");
        e.details.forEach(function (d) {
          var li = document.createElement("li");
          li.textContent = (d.field ? d.field + ": " : "") + d.message;
          list.appendChild(li);
        });
        box.appendChild(list);
      }
      var fields = [e.field].concat((e.details || []).map(function (d) { return d.field; }));
      fields.forEach(function (f) {
        var input = f && $(FIELD_INPUTS[f] || FIELD_INPUTS[String(f).split(".")[0]] || "");
        if (input) { input.classList.add("invalid"); input.setAttribute("aria-invalid", "true"); }
      });
      show(box, true);
      setText($("form-status"), "");
      idempotencyKey = newKey();
    }

    function busy(on, text) {
      $("start").disabled = on;
      setText($("form-status"), text || "");
    }

    function uploadMesh() {
      var input = $("mesh-file");
      var file = input.files && input.files[0];
      var scale = $("mesh-scale").value;
      if (!file) {
        return Promise.resolve({ error: { status: 0, code: "missing_file", message: "choose a mesh file to upload", field: "file", details: [] } });
      }
      if (uploaded && uploaded.file === file && uploaded.scale === scale) {
        return Promise.resolve({ mesh: uploaded.mesh });
      }
      var formData = new FormData();
      formData.append("file", file, file.name);
      busy(true, "Uploading and checking the mesh…");
      return call("POST", data.meshes + "?scale=" + encodeURIComponent(scale), { form: formData }).then(function (result) {
        if (!result.ok) return { error: errorOf(result) };
        uploaded = { file: file, scale: scale, mesh: result.body };
        var r = result.body.report || {};
        setText($("mesh-report"), "Uploaded " + result.body.filename + ": " + fmtInt(r.vertices) + " vertices, " +
          fmtInt(r.faces) + " faces, " + (r.extents || []).map(function (x) { return x.toFixed(3); }).join(" × ") + " m" +
          (r.watertight ? ", watertight" : ", not watertight") + ((r.warnings || []).length ? " — " + r.warnings.join("; ") : ""));
        return { mesh: result.body };
      });
    }

    function createScenario(mesh) {
      var scale = $("mesh-scale").value;
      var body = {
        name: $("scenario-name").value,
        object: { mesh_id: mesh.id, scale: Number(scale), mass: Number($("mass").value) },
        support: { builtin: $("support").value },
      };
      var key = JSON.stringify(body);
      if (made && made.key === key) {
        // The same scenario as the last attempt (whose job was refused): reuse it.
        return Promise.resolve({ ok: true, status: 201, body: made.scenario });
      }
      busy(true, "Creating the scenario…");
      return call("POST", data.scenarios, { json: body }).then(function (result) {
        if (result.ok) made = { key: key, scenario: result.body };
        return result;
      });
    }

    function submitJob(body) {
      busy(true, "Submitting the job…");
      return call("POST", data.jobs, { json: body, headers: { "Idempotency-Key": idempotencyKey } }).then(function (result) {
        if (!result.ok) { busy(false); showError("Job", errorOf(result)); return; }
        setText($("form-status"), "Job " + result.body.id + " queued.");
        window.location.assign(data.job_page + result.body.id);
      });
    }

    form.addEventListener("change", toggle);
    form.addEventListener("input", preview);
    form.addEventListener("submit", function (event) {
      event.preventDefault();
      clearErrors();
      var body;
      try {
        body = jobBody();
      } catch (e) {
        showError("Options", { status: 0, code: "invalid_json", message: e.message, field: null, details: [] });
        $("advanced").classList.add("invalid");
        return;
      }
      if (source() !== "upload") { submitJob(body); return; }
      uploadMesh().then(function (step) {
        if (step.error) { busy(false); showError("Upload", step.error); return null; }
        return createScenario(step.mesh).then(function (result) {
          if (!result.ok) { busy(false); showError("Scenario", errorOf(result)); return; }
          body.scenario_id = result.body.id;
          delete body.scenario;
          submitJob(body);
        });
      });
    });
    toggle();
  }

  // --------------------------------------------------------------------- main

  if (page === "jobs") jobsPage();
  else if (page === "job") jobPage();
  else if (page === "new_job") newJobPage();
})();
