// app.js: the CrossGen page: upload a shape, follow the job, show and download its results.
//
// Talks only to this server's JSON API under /v1 (same origin, no external requests):
//   POST /v1/jobs (multipart: file + options) -> job
//   GET  /v1/jobs/{id} -> job {status, stage, progress, error, artifacts: [{name, bytes, url}]}
//   GET  /v1/jobs/{id}/artifacts/{name} -> the file
(function () {
  "use strict";

  const API = "/v1";
  const POLL_MS = 400;
  const FINAL = ["succeeded", "failed", "cancelled"];
  const $ = (id) => document.getElementById(id);
  const state = { file: null, job: null, viewer: null, loaded: false };

  function headers() {
    const key = $("api_key").value.trim();
    return key ? { Authorization: "Bearer " + key } : {};
  }

  function setStatus(text, stage, progress) {
    $("status-text").textContent = text;
    $("stage").textContent = stage || "";
    if (progress !== undefined) $("progress").value = progress;
  }

  function showError(message) {
    const el = $("error");
    el.hidden = !message;
    el.textContent = message || "";
  }

  async function problem(response) {
    try {
      const body = await response.json();
      if (typeof body.detail === "string") return body.detail;
      return JSON.stringify(body.detail || body);
    } catch (e) {
      return response.status + " " + response.statusText;
    }
  }

  function chooseFile(file) {
    state.file = file || null;
    $("drop-text").textContent = file ? file.name + " (" + formatBytes(file.size) + ")"
      : "Choose or drop a mesh or point cloud";
    $("submit").disabled = !file;
  }

  function formatBytes(n) {
    if (n < 1024) return n + " B";
    if (n < 1048576) return (n / 1024).toFixed(1) + " KiB";
    return (n / 1048576).toFixed(1) + " MiB";
  }

  async function submit(event) {
    event.preventDefault();
    if (!state.file) return;
    const form = new FormData();
    form.append("file", state.file, state.file.name);
    form.append("target_faces", $("target_faces").value);
    form.append("field", $("field").value);
    form.append("surface", $("surface").value);
    $("submit").disabled = true;
    showError("");
    resetResults();
    setStatus("Uploading " + state.file.name + " ...", "", 0);
    try {
      const response = await fetch(API + "/jobs", { method: "POST", body: form, headers: headers() });
      if (!response.ok) throw new Error(await problem(response));
      state.job = await response.json();
      history.replaceState(null, "", "?job=" + encodeURIComponent(state.job.id));
      poll();
    } catch (e) {
      setStatus("Upload failed.", "", 0);
      showError(e.message);
      $("submit").disabled = false;
    }
  }

  async function poll() {
    const job = state.job;
    try {
      const response = await fetch(job.links ? job.links.self : API + "/jobs/" + job.id,
        { headers: headers(), cache: "no-store" });
      if (!response.ok) throw new Error(await problem(response));
      state.job = await response.json();
    } catch (e) {
      showError("Lost contact with the server: " + e.message + " (retrying)");
      setTimeout(poll, POLL_MS * 5);
      return;
    }
    const j = state.job;
    $("cancel").hidden = FINAL.indexOf(j.status) >= 0;
    showError(j.error ? j.error.code + ": " + j.error.message : "");
    setStatus("Job " + j.id + ": " + j.status, j.stage, j.progress);
    document.body.dataset.jobStatus = j.status;
    if (FINAL.indexOf(j.status) < 0) {
      setTimeout(poll, POLL_MS);
      return;
    }
    $("submit").disabled = !state.file;
    if (j.status === "succeeded") {
      setStatus("Job " + j.id + ": succeeded", "done", 1);
      showTimings(j.timings || {});
      showArtifacts(j.artifacts || []);
      await loadResults(j.artifacts || []);
    }
  }

  async function cancel() {
    const job = state.job;
    if (!job || !job.links) return;
    $("cancel").disabled = true;
    try {
      const response = await fetch(job.links.cancel, { method: "POST", headers: headers() });
      if (!response.ok) throw new Error(await problem(response));
    } catch (e) {
      showError("Cancel failed: " + e.message);
    } finally {
      $("cancel").disabled = false;
    }
  }

  function showTimings(timings) {
    const table = $("timings");
    table.replaceChildren();
    for (const [stage, seconds] of Object.entries(timings)) {
      const row = table.insertRow();
      row.insertCell().textContent = stage;
      row.insertCell().textContent = Number(seconds).toFixed(2) + " s";
    }
    table.hidden = table.rows.length === 0;
  }

  function showArtifacts(artifacts) {
    const list = $("artifact-list");
    list.replaceChildren();
    for (const a of artifacts) {
      const li = document.createElement("li");
      const link = document.createElement("a");
      link.href = a.url;
      link.download = a.name;
      link.textContent = a.name;
      link.dataset.artifact = a.name;
      link.addEventListener("click", (e) => downloadWithKey(e, a));
      const size = document.createElement("span");
      size.textContent = formatBytes(a.bytes);
      li.append(link, size);
      list.append(li);
    }
    $("downloads").hidden = artifacts.length === 0;
  }

  /** With an API key a plain link cannot send it: fetch with the header, save from a blob. */
  async function downloadWithKey(event, artifact) {
    if (!$("api_key").value.trim()) return; // keys off: the plain link works
    event.preventDefault();
    try {
      const url = URL.createObjectURL(await fetchArtifact(artifact, "blob"));
      const a = document.createElement("a");
      a.href = url;
      a.download = artifact.name;
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 10000);
    } catch (e) {
      showError(e.message);
    }
  }

  async function fetchArtifact(artifact, kind) {
    const response = await fetch(artifact.url, { headers: headers() });
    if (!response.ok) throw new Error(artifact.name + ": " + (await problem(response)));
    return kind === "text" ? response.text() : kind === "blob" ? response.blob() : response.arrayBuffer();
  }

  async function loadResults(artifacts) {
    const byName = Object.fromEntries(artifacts.map((a) => [a.name, a]));
    const notes = [];
    for (const [name, img] of [["preview_field.png", "preview-field"], ["preview_quad.png", "preview-quad"]]) {
      const el = $(img);
      el.parentElement.hidden = !byName[name];
      if (!byName[name]) continue;
      try {
        // fetched with the API key header, then shown from a local object URL
        el.src = URL.createObjectURL(await fetchArtifact(byName[name], "blob"));
      } catch (e) { notes.push(e.message); }
    }
    $("previews").hidden = !byName["preview_field.png"] && !byName["preview_quad.png"];
    try {
      if (!state.viewer) state.viewer = new window.CrossgenViewer.Viewer($("viewer"));
      state.viewer.shade = $("shade").value;
      if (byName["quad_mesh.obj"]) {
        const mesh = window.CrossgenViewer.parseOBJ(await fetchArtifact(byName["quad_mesh.obj"], "text"));
        state.viewer.setQuadMesh(mesh);
      }
      if (byName["cross_field.npz"]) {
        const npz = await window.CrossgenViewer.parseNPZ(await fetchArtifact(byName["cross_field.npz"]));
        state.viewer.setCrossField(npz);
      }
      state.viewer.render();
      state.loaded = true;
      document.body.dataset.viewer = "ready";
    } catch (e) {
      notes.push("3D view: " + e.message);
      document.body.dataset.viewer = "error";
    }
    if (notes.length) showError(notes.join("; "));
  }

  function resetResults() {
    $("downloads").hidden = true;
    $("previews").hidden = true;
    $("timings").hidden = true;
    delete document.body.dataset.viewer;
    delete document.body.dataset.jobStatus;
  }

  function bindDrop() {
    const drop = $("drop");
    for (const type of ["dragenter", "dragover"]) {
      drop.addEventListener(type, (e) => { e.preventDefault(); drop.classList.add("over"); });
    }
    for (const type of ["dragleave", "drop"]) {
      drop.addEventListener(type, () => drop.classList.remove("over"));
    }
    drop.addEventListener("drop", (e) => {
      e.preventDefault();
      if (e.dataTransfer.files.length) chooseFile(e.dataTransfer.files[0]);
    });
  }

  function init() {
    $("file").addEventListener("change", (e) => chooseFile(e.target.files[0]));
    $("job-form").addEventListener("submit", submit);
    $("cancel").addEventListener("click", cancel);
    for (const box of document.querySelectorAll("[data-layer]")) {
      box.addEventListener("change", () => state.viewer && state.viewer.setLayer(box.dataset.layer, box.checked));
    }
    $("shade").addEventListener("change", () => state.viewer && state.viewer.setShade($("shade").value));
    const saved = window.localStorage && localStorage.getItem("crossgen_api_key");
    if (saved) $("api_key").value = saved;
    $("api_key").addEventListener("change", () => localStorage.setItem("crossgen_api_key", $("api_key").value));
    bindDrop();
    try {
      state.viewer = new window.CrossgenViewer.Viewer($("viewer"));
    } catch (e) {
      $("viewer-hint").textContent = e.message;
    }
    // ?job=<id> follows (or shows) an existing job: reload-safe and shareable with its key
    const id = new URLSearchParams(location.search).get("job");
    if (id && /^j[0-9a-f]{24}$/.test(id)) {
      state.job = { id: id };
      setStatus("Job " + id + ": loading ...", "", 0);
      poll();
    }
  }

  window.crossgenApp = state;
  document.addEventListener("DOMContentLoaded", init);
})();
