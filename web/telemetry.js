// The telemetry websocket (WS /ws/telemetry?token=…&decimate=N): JSON frames to a callback,
// reconnecting with exponential backoff until stopped.

const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 10000;

export class Telemetry {
  /** `token()`: the bearer token to connect with; `onFrame(frame)`; `onState(state)` with
   * "connecting" | "live" | "reconnecting"; `onRefused()` when a connection closed without
   * ever opening (the server refuses an invalid token that way). */
  constructor({ token, decimate = 2, onFrame, onState, onRefused }) {
    this.token = token;
    this.decimate = decimate;
    this.onFrame = onFrame;
    this.onState = onState;
    this.onRefused = onRefused;
    this.socket = null;
    this.timer = null;
    this.backoffMs = BACKOFF_MIN_MS;
    this.running = false;
    this.live = false; // a frame arrived since the last (re)connect
  }

  url() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const query = new URLSearchParams({ token: this.token(), decimate: String(this.decimate) });
    return `${scheme}://${location.host}/ws/telemetry?${query}`;
  }

  start() {
    this.running = true;
    this.connect("connecting");
  }

  stop() {
    this.running = false;
    clearTimeout(this.timer);
    if (this.socket) {
      const socket = this.socket;
      this.socket = null;
      socket.onclose = socket.onmessage = socket.onopen = socket.onerror = null;
      // Closing mid-handshake makes the browser log an error: close once it is open instead.
      if (socket.readyState === WebSocket.CONNECTING) socket.onopen = () => socket.close(1000, "logged out");
      else socket.close(1000, "logged out");
    }
  }

  connect(state) {
    this.onState(state);
    const socket = new WebSocket(this.url());
    let opened = false;
    this.socket = socket;
    socket.onopen = () => {
      opened = true;
    };
    socket.onmessage = (event) => {
      let frame;
      try {
        frame = JSON.parse(event.data);
      } catch {
        return; // a malformed frame is skipped
      }
      if (!this.live) {
        this.live = true;
        this.backoffMs = BACKOFF_MIN_MS;
        this.onState("live");
      }
      this.onFrame(frame);
    };
    socket.onerror = () => {}; // the close event that follows handles it
    socket.onclose = () => {
      if (this.socket !== socket || !this.running) return;
      this.socket = null;
      this.live = false;
      if (!opened) this.onRefused();
      this.onState("reconnecting");
      this.timer = setTimeout(() => this.running && this.connect("reconnecting"), this.backoffMs);
      this.backoffMs = Math.min(BACKOFF_MAX_MS, this.backoffMs * 2);
    };
  }
}
