// Minimal viewer: hello -> open -> camera; draws each binary frame and acks it.
"use strict";
const canvas = document.getElementById("view");
const context2d = canvas.getContext("2d");
const statusText = document.getElementById("status");
const statsText = document.getElementById("stats");
const errorText = document.getElementById("error");
const datasetSelect = document.getElementById("dataset");
const modeSelect = document.getElementById("mode");

let socket = null;
let orbit = null; // {target, distance, azimuth, elevation, up, base}
let pendingCamera = false;

function send(message) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(message));
}

function cameraMessage() {
  const o = orbit;
  const ce = Math.cos(o.elevation), se = Math.sin(o.elevation);
  const eye = [o.target[0] + o.distance * ce * Math.cos(o.azimuth),
               o.target[1] + o.distance * ce * Math.sin(o.azimuth),
               o.target[2] + o.distance * se];
  return Object.assign({}, o.base, {type: "camera", eye: eye, target: o.target, up: [0, 0, 1]});
}

function requestCamera() {
  // At most one camera message per animation frame; the newest view wins.
  if (pendingCamera || !orbit) return;
  pendingCamera = true;
  requestAnimationFrame(() => { pendingCamera = false; send(cameraMessage()); });
}

function onOpened(message) {
  const c = message.camera;
  const d = [c.eye[0] - c.target[0], c.eye[1] - c.target[1], c.eye[2] - c.target[2]];
  const distance = Math.hypot(d[0], d[1], d[2]);
  orbit = {target: c.target, distance: distance, azimuth: Math.atan2(d[1], d[0]),
           elevation: Math.asin(Math.max(-1, Math.min(1, d[2] / distance))),
           base: {projection: c.projection, fov_y_deg: c.fov_y_deg, near: c.near, far: c.far}};
  requestCamera();
}

async function onFrame(buffer) {
  const view = new DataView(buffer);
  const headerLength = view.getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, headerLength)));
  const blob = new Blob([new Uint8Array(buffer, 4 + headerLength)], {type: "image/" + header.codec});
  const bitmap = await createImageBitmap(blob);
  canvas.width = bitmap.width; canvas.height = bitmap.height;
  context2d.drawImage(bitmap, 0, 0);
  send({type: "ack", frame: header.frame});
  statusText.textContent = header.renderer + ", " + header.ensembles + " ensembles, " +
    header.render_ms.toFixed(0) + " ms";
}

function connect() {
  socket = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  socket.binaryType = "arraybuffer";
  socket.onopen = () => {
    statusText.textContent = "connected";
    send({type: "hello", protocol: 1, viewport: {width: canvas.width, height: canvas.height},
          device_pixel_ratio: 1, client: "apbr minimal viewer"});
  };
  socket.onmessage = (event) => {
    if (event.data instanceof ArrayBuffer) { onFrame(event.data); return; }
    const message = JSON.parse(event.data);
    if (message.type === "datasets") {
      datasetSelect.innerHTML = "";
      for (const d of message.list) datasetSelect.add(new Option(d.name, d.name));
      if (message.list.length) send({type: "open", dataset: message.list[0].name});
    } else if (message.type === "opened") {
      onOpened(message);
    } else if (message.type === "stats") {
      statsText.textContent = "budget " + (message.used_bytes / 1e6).toFixed(1) + " / " +
        (message.budget_bytes / 1e6).toFixed(0) + " MB";
    } else if (message.type === "error") {
      errorText.textContent = message.code + ": " + message.message;
    }
  };
  socket.onclose = () => { statusText.textContent = "disconnected, retrying"; setTimeout(connect, 2000); };
}

let drag = null;
canvas.addEventListener("mousedown", (e) => { drag = {x: e.clientX, y: e.clientY}; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", (e) => {
  if (!drag || !orbit) return;
  orbit.azimuth -= (e.clientX - drag.x) * 0.01;
  orbit.elevation = Math.max(-1.5, Math.min(1.5, orbit.elevation + (e.clientY - drag.y) * 0.01));
  drag = {x: e.clientX, y: e.clientY};
  requestCamera();
});
canvas.addEventListener("wheel", (e) => {
  if (!orbit) return;
  e.preventDefault();
  orbit.distance *= Math.exp(e.deltaY * 0.001);
  requestCamera();
}, {passive: false});
datasetSelect.addEventListener("change", () => send({type: "open", dataset: datasetSelect.value}));
modeSelect.addEventListener("change", () => send({type: "render", mode: modeSelect.value}));
connect();
