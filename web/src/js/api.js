// REST client: JSON in and out, the bearer token on every request, and the API's reason on failure.
import { getToken } from "./auth.js";

export class ApiError extends Error {
  constructor(status, reason, body) {
    super(reason);
    this.status = status;
    this.reason = reason;
    this.body = body;
  }
}

// The API's errors are {"detail": "reason"} or, for validation, {"detail": [...], "message": "..."}.
export function reasonOf(status, body, fallback) {
  if (body && typeof body === "object") {
    if (typeof body.message === "string" && body.message) return body.message;
    if (typeof body.detail === "string" && body.detail) return body.detail;
    if (Array.isArray(body.detail)) {
      return body.detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
    }
    if (typeof body.reason === "string" && body.reason) return body.reason;
  }
  return fallback || `HTTP ${status}`;
}

// The rig this page shows: ?rig=<id> in the URL (a fleet); none = the API's default rig.
export function currentRig() {
  return new URLSearchParams(window.location.search).get("rig") || "";
}

// Per-rig resources of the shown rig go to /api/rigs/{rig}/... (docs/API.md, "Fleet"):
// /api/rig[/x] -> /api/rigs/{rig}[/x]; /api/{moves,controller,estimators,params}... likewise.
const PER_RIG = /^\/api\/(moves|controller|estimators|params)(\/|\?|$)/;
const DEFAULT_RIG_ONLY = /^\/api\/(experiments|sequences)(\/|\?|$)/;

export function rigPath(path, rig = currentRig()) {
  if (!rig) return path;
  const id = encodeURIComponent(rig);
  if (path === "/api/rig" || path.startsWith("/api/rig/") || path.startsWith("/api/rig?")) {
    return `/api/rigs/${id}${path.slice("/api/rig".length)}`;
  }
  if (PER_RIG.test(path)) return `/api/rigs/${id}/${path.slice("/api/".length)}`;
  return path;
}

export async function request(method, path, body, { timeoutMs = 15000 } = {}) {
  if (currentRig() && method !== "GET" && DEFAULT_RIG_ONLY.test(path)) {
    // experiments and sequences drive the API's default rig only: never start one from a page
    // that shows another rig
    throw new ApiError(409, `${path.split("?")[0]} runs on the default rig only: open the dashboard without ?rig= to use it`);
  }
  path = rigPath(path);
  const headers = { Accept: "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  const init = { method, headers };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const ctl = new AbortController();
  const timer = setTimeout(() => ctl.abort(), timeoutMs);
  init.signal = ctl.signal;
  let res;
  try {
    res = await fetch(path, init);
  } catch (err) {
    const why = err.name === "AbortError" ? `no answer within ${timeoutMs / 1000} s` : err.message;
    throw new ApiError(0, `${method} ${path}: ${why} (is the API running?)`);
  } finally {
    clearTimeout(timer);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) throw new ApiError(res.status, reasonOf(res.status, data, `${res.status} ${res.statusText}`), data);
  return data;
}

export const get = (path, opts) => request("GET", path, undefined, opts);
export const post = (path, body, opts) => request("POST", path, body ?? {}, opts);
export const put = (path, body, opts) => request("PUT", path, body ?? {}, opts);
export const patch = (path, body, opts) => request("PATCH", path, body ?? {}, opts);
export const del = (path, opts) => request("DELETE", path, undefined, opts);
