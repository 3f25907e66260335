// gcs-planner live view: vehicle summaries arrive over the /api/live WebSocket; a vehicle's plan
// and trail are fetched from /api/vehicles/ID when it is new or its plan changes. Everything is
// drawn on one canvas in map-frame metres (x east, y north; north up). The plan carries the
// keep-out zones it was planned around: a zone or clear_zone in flight publishes a new plan, so
// the zones drawn are always the latest plan's.
"use strict";

const COLORS = {
  plan: "#ffffff",
  planOutline: "#000000",
  trail: "#00ffa0",
  vehicle: "#ff00ff",  // the tests look for this colour in screenshots: keep it unique
  candidates: { mutation: "#ffb000", evolution: "#40c4ff", reproduction: "#ff6e6e" },
  zone: "#dc143c",  // crimson, as the figures draw zones; the tests look for it too
  zoneFill: "rgba(220, 20, 60, 0.16)",
  zoneHatch: "rgba(220, 20, 60, 0.55)",
};
const TRAIL_STEP_M = 0.5;
const RECONNECT_MS = 1000;

const vehicles = new Map();  // id -> {summary, plan, trail: [[x, y, z], ...], fetchedVersion}
const images = new Map();    // map URL -> HTMLImageElement
const canvas = document.getElementById("map");
const context = canvas.getContext("2d");
const list = document.getElementById("vehicles");
const connection = document.getElementById("connection");
let drawPending = false;
let zoneHatch = null;  // the canvas pattern of a zone's hatch, made once

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const socket = new WebSocket(`${scheme}://${location.host}/api/live`);
  socket.onopen = () => setConnection("live", "live");
  socket.onmessage = (event) => {
    const message = JSON.parse(event.data);
    if (message.type === "vehicles") message.vehicles.forEach(update);
    render();
  };
  socket.onclose = () => {
    setConnection("lost", "connection lost, retrying…");
    setTimeout(connect, RECONNECT_MS);
  };
}

function setConnection(state, text) {
  connection.className = `connection ${state}`;
  connection.textContent = text;
}

function update(summary) {
  let vehicle = vehicles.get(summary.id);
  if (!vehicle) {
    vehicle = { summary, plan: null, trail: [], fetchedVersion: -1, fetching: false };
    vehicles.set(summary.id, vehicle);
  }
  vehicle.summary = summary;
  const p = summary.position;
  const last = vehicle.trail[vehicle.trail.length - 1];
  if (p && (!last || Math.hypot(p[0] - last[0], p[1] - last[1], p[2] - last[2]) >= TRAIL_STEP_M)) {
    vehicle.trail.push(p);
  }
  if (vehicle.fetchedVersion !== summary.plan_version && !vehicle.fetching) fetchVehicle(vehicle);
  if (summary.map) loadImage(summary.map.url);
}

async function fetchVehicle(vehicle) {
  vehicle.fetching = true;
  try {
    const response = await fetch(`/api/vehicles/${encodeURIComponent(vehicle.summary.id)}`);
    if (response.ok) {
      const full = await response.json();
      vehicle.plan = full.plan;
      vehicle.trail = full.trail;
      vehicle.fetchedVersion = full.plan_version;
      render();
    }
  } catch {
    // The server went away: the next summary after it is back fetches again.
  } finally {
    vehicle.fetching = false;
  }
}

function loadImage(url) {
  if (images.has(url)) return;
  const image = new Image();
  image.onload = render;
  image.src = url;
  images.set(url, image);
}

function render() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    draw();
    renderList();
  });
}

// --- the map ----------------------------------------------------------------------------------

function backgroundMap() {
  for (const vehicle of vehicles.values()) {
    const map = vehicle.summary.map;
    if (map && images.get(map.url)?.complete) return { map, image: images.get(map.url) };
  }
  return null;
}

function bounds(background) {
  if (background) return background.map.extent_m;
  const box = [Infinity, -Infinity, Infinity, -Infinity];
  const add = (p) => {
    box[0] = Math.min(box[0], p[0]); box[1] = Math.max(box[1], p[0]);
    box[2] = Math.min(box[2], p[1]); box[3] = Math.max(box[3], p[1]);
  };
  for (const vehicle of vehicles.values()) {
    (vehicle.plan?.waypoints || []).forEach(add);
    (vehicle.plan?.zones || []).forEach((zone) => zone.polygon.forEach(add));
    vehicle.trail.forEach(add);
    if (vehicle.summary.position) add(vehicle.summary.position);
  }
  if (!isFinite(box[0])) return [0, 100, 0, 100];
  const margin = Math.max(10, 0.05 * Math.max(box[1] - box[0], box[3] - box[2]));
  return [box[0] - margin, box[1] + margin, box[2] - margin, box[3] + margin];
}

function draw() {
  const ratio = window.devicePixelRatio || 1;
  const width = canvas.clientWidth, height = canvas.clientHeight;
  if (canvas.width !== Math.round(width * ratio) || canvas.height !== Math.round(height * ratio)) {
    canvas.width = Math.round(width * ratio);
    canvas.height = Math.round(height * ratio);
  }
  context.setTransform(ratio, 0, 0, ratio, 0, 0);
  context.fillStyle = "#0d0f12";
  context.fillRect(0, 0, width, height);

  const background = backgroundMap();
  const [x0, x1, y0, y1] = bounds(background);
  const scale = Math.min(width / (x1 - x0), height / (y1 - y0));
  const left = (width - scale * (x1 - x0)) / 2, top = (height - scale * (y1 - y0)) / 2;
  const toScreen = (p) => [left + (p[0] - x0) * scale, top + (y1 - p[1]) * scale];

  if (background) {
    context.imageSmoothingEnabled = false;
    context.drawImage(background.image, left, top, scale * (x1 - x0), scale * (y1 - y0));
  }
  // Zones under every path and vehicle; the ids the canvas shows, for whoever reads the page.
  const drawn = [];
  for (const vehicle of vehicles.values()) {
    for (const zone of vehicle.plan?.zones || []) {
      drawZone(zone, toScreen);
      drawn.push(zone.id);
    }
  }
  canvas.dataset.zones = drawn.join(" ");
  for (const vehicle of vehicles.values()) drawVehicle(vehicle, toScreen);
}

function hatchPattern() {
  if (zoneHatch) return zoneHatch;
  const tile = document.createElement("canvas");
  tile.width = tile.height = 10;
  const pen = tile.getContext("2d");
  pen.strokeStyle = COLORS.zoneHatch;
  pen.lineWidth = 1.5;
  pen.beginPath();  // one diagonal, and the corners of the next, so the tiles join
  pen.moveTo(0, 10); pen.lineTo(10, 0);
  pen.moveTo(-1, 1); pen.lineTo(1, -1);
  pen.moveTo(9, 11); pen.lineTo(11, 9);
  pen.stroke();
  zoneHatch = context.createPattern(tile, "repeat");
  return zoneHatch;
}

// A keep-out zone: light fill, hatch, outline (dashed when it has a floor: flown under), its id.
function drawZone(zone, toScreen) {
  if (!zone.polygon || zone.polygon.length < 3) return;
  const corners = zone.polygon.map(toScreen);
  context.beginPath();
  corners.forEach(([sx, sy], i) => (i === 0 ? context.moveTo(sx, sy) : context.lineTo(sx, sy)));
  context.closePath();
  context.fillStyle = COLORS.zoneFill;
  context.fill();
  context.fillStyle = hatchPattern();
  context.fill();
  context.strokeStyle = COLORS.zone;
  context.lineWidth = 2;
  context.setLineDash(zone.floor_m > 0 ? [7, 5] : []);
  context.stroke();
  context.setLineDash([]);
  const cx = corners.reduce((sum, p) => sum + p[0], 0) / corners.length;
  const cy = corners.reduce((sum, p) => sum + p[1], 0) / corners.length;
  context.font = "bold 12px system-ui, sans-serif";
  context.textAlign = "center";
  context.textBaseline = "middle";
  context.lineWidth = 3;
  context.strokeStyle = "#ffffff";
  context.strokeText(zone.id, cx, cy);
  context.fillStyle = COLORS.zone;
  context.fillText(zone.id, cx, cy);
  context.textAlign = "start";
  context.textBaseline = "alphabetic";
}

function polyline(points, toScreen, color, width, dash = []) {
  if (!points || points.length < 2) return;
  context.beginPath();
  points.forEach((p, i) => {
    const [sx, sy] = toScreen(p);
    if (i === 0) context.moveTo(sx, sy); else context.lineTo(sx, sy);
  });
  context.strokeStyle = color;
  context.lineWidth = width;
  context.setLineDash(dash);
  context.lineJoin = "round";
  context.stroke();
  context.setLineDash([]);
}

function drawVehicle(vehicle, toScreen) {
  const plan = vehicle.plan;
  if (plan) {
    for (const candidate of plan.candidates) {
      const color = COLORS.candidates[candidate.name] || "#bbbbbb";
      // Wide under the plan: where a candidate follows the plan its colour edges the line.
      polyline(candidate.path, toScreen, color, 6, [8, 6]);
    }
    polyline(plan.waypoints, toScreen, COLORS.planOutline, 4.5);
    polyline(plan.waypoints, toScreen, COLORS.plan, 2.5);
  }
  polyline(vehicle.trail, toScreen, COLORS.trail, 2.5);
  const p = vehicle.summary.position;
  if (!p) return;
  const [sx, sy] = toScreen(p);
  context.beginPath();
  context.arc(sx, sy, 8, 0, 2 * Math.PI);
  context.fillStyle = COLORS.vehicle;
  context.fill();
  context.lineWidth = 2;
  context.strokeStyle = "#ffffff";
  context.stroke();
  const yaw = vehicle.summary.yaw_deg;
  if (typeof yaw === "number") {  // heading: yaw_deg is map-frame ENU, anticlockwise from east
    const a = (yaw * Math.PI) / 180;
    context.beginPath();
    context.moveTo(sx + 8 * Math.cos(a), sy - 8 * Math.sin(a));
    context.lineTo(sx + 16 * Math.cos(a), sy - 16 * Math.sin(a));
    context.stroke();
  }
  context.font = "13px system-ui, sans-serif";
  context.fillStyle = "#ffffff";
  context.fillText(vehicle.summary.id, sx + 12, sy - 10);
}

// --- the list ---------------------------------------------------------------------------------

function number(value, digits, unit) {
  return typeof value === "number" ? `${value.toFixed(digits)} ${unit}` : "–";
}

function battery(summary) {
  const b = summary.battery;
  if (!b) return "–";
  const parts = [];
  if (typeof b.remaining === "number") parts.push(`${Math.round(100 * b.remaining)} %`);
  if (typeof b.voltage_v === "number") parts.push(`${b.voltage_v.toFixed(2)} V`);
  return parts.join(", ") || "–";
}

function row(term, value) {
  const dt = document.createElement("dt");
  dt.textContent = term;
  const dd = document.createElement("dd");
  dd.textContent = value;
  return [dt, dd];
}

function renderList() {
  if (vehicles.size === 0) return;
  list.replaceChildren(...[...vehicles.values()].map(({ summary, plan }) => {
    const card = document.createElement("section");
    card.className = "vehicle-card";
    card.dataset.id = summary.id;
    const title = document.createElement("h2");
    title.textContent = summary.id;
    const phase = document.createElement("span");
    phase.className = `phase ${summary.phase || ""}`;
    const progress = typeof summary.progress === "number" && summary.progress > 0 &&
      summary.progress < 1 ? ` ${Math.round(100 * summary.progress)} %` : "";
    phase.textContent = (summary.phase || "–") + progress;
    const p = summary.position;
    const details = document.createElement("dl");
    details.append(
      ...row("phase", ""),
      ...row("mode", `${summary.mode || "–"}${summary.armed ? ", armed" : ""}`),
      ...row("position", p ? p.map((v) => v.toFixed(1)).join(", ") + " m" : "–"),
      ...row("cross-track", number(summary.cross_track_m, 2, "m")),
      ...row("battery", battery(summary)),
      ...row("plan", plan ? `${number(plan.length_m, 1, "m")} (${plan.chosen})` : "–"),
      ...row("zones", plan?.zones?.length ? plan.zones.map((z) => z.id).join(", ") : "–"),
    );
    details.children[1].replaceChildren(phase);
    card.append(title, details);
    if (summary.error) {
      const error = document.createElement("div");
      error.className = "error";
      error.textContent = summary.error;
      card.append(error);
    }
    return card;
  }));
}

new ResizeObserver(render).observe(canvas);
connect();
