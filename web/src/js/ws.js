// WebSocket client for /ws/telemetry with automatic reconnect (backoff up to 5 s).
import { currentRig } from "./api.js";
import { getToken } from "./auth.js";

export class Telemetry {
  constructor({ channels, rateHz, onFrame, onState }) {
    this.channels = channels;
    this.rateHz = rateHz;
    this.onFrame = onFrame;
    this.onState = onState || (() => {});
    this.ws = null;
    this.backoff = 250;
    this.frames = 0;
    this.bytes = 0;
    this.dropped = 0;
    this.skipped = 0; // frames the API could not build on time (its event loop stalled)
    this.lastSeq = 0;
    this.closed = false;
  }

  url() {
    const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
    const q = new URLSearchParams({ channels: this.channels.join(","), rate_hz: String(this.rateHz) });
    const token = getToken();
    if (token) q.set("token", token);
    const rig = currentRig();
    if (rig) q.set("rig", rig); // the rig this page shows (a fleet)
    return `${proto}//${window.location.host}/ws/telemetry?${q}`;
  }

  // Change the subscription (the next reconnect asks for it too).
  setChannels(channels) {
    const next = [...new Set(channels)].sort();
    if (next.join(",") === [...this.channels].sort().join(",")) return;
    this.channels = next;
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify({ channels: next }));
  }

  start() {
    this.closed = false;
    this._connect();
  }

  stop() {
    this.closed = true;
    if (this.ws) this.ws.close();
  }

  _connect() {
    const ws = new WebSocket(this.url());
    this.ws = ws;
    this.onState("connecting");
    ws.onopen = () => {
      this.backoff = 250;
      this.onState("open");
    };
    ws.onmessage = (ev) => {
      this.frames++;
      this.bytes += ev.data.length;
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return;
      }
      if (msg.type === "telemetry") {
        this.dropped = msg.dropped ?? this.dropped;
        this.skipped = msg.skipped ?? this.skipped;
        this.lastSeq = msg.seq ?? this.lastSeq;
      }
      this.onFrame(msg);
    };
    ws.onclose = (ev) => {
      this.ws = null;
      this.onState("closed", ev.reason || `code ${ev.code}`);
      if (this.closed) return;
      setTimeout(() => this._connect(), this.backoff);
      this.backoff = Math.min(5000, this.backoff * 2);
    };
    ws.onerror = () => {
      /* onclose follows */
    };
  }
}
