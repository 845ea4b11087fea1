// The embedded 3D view: viser's client from /viser/, its websocket on viser's own port
// (scene.port of /api/status; null when the 3D view is not running).

export class SceneView {
  constructor() {
    this.frame = document.getElementById("viewer");
    this.note = document.getElementById("viewer-unavailable");
    this.port = undefined; // the port shown; null = unavailable, undefined = not known yet
  }

  show(port) {
    if ((port ?? null) === this.port) return;
    this.port = port ?? null;
    if (this.port === null) {
      this.hide("3D view unavailable");
      return;
    }
    this.frame.src = `/viser/?websocket=ws://${location.hostname}:${this.port}`;
    this.frame.hidden = false;
    this.note.hidden = true;
  }

  reset() {
    this.port = undefined;
    this.hide("3D view: waiting for the server's status…");
  }

  hide(text) {
    this.frame.removeAttribute("src");
    this.frame.hidden = true;
    this.note.textContent = text;
    this.note.hidden = false;
  }
}
