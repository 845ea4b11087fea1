"""Read-only 3D view of the running server (viser): couch, target, residual and beam.

World frame = treatment room, isocentre at the origin, axes after DESIGN.md (lat = X,
long = Y, vert = Z, +Z up). Inputs are in mm; scene units are metres. The view has no
controls that change anything (viser has no authentication): it only shows the latest frame.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from control_core.profile import AXES, Profile, Table

logger = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

SOURCE_Z_M = 1.0
"""Beam source height above the isocentre (source-axis distance, gantry at 0°), m."""
FIELD_SIZE_M = 0.1
"""Side of the square beam field at the isocentre, m."""
FLOOR_Z_M = -1.24
"""Floor height relative to the isocentre, m."""

BEAM_ON_STYLE = ((255, 230, 0), 0.45)
"""Beam colour (RGB) and opacity while the beam is on."""
BEAM_OFF_STYLE = ((150, 150, 150), 0.08)
"""Beam colour (RGB) and opacity while the beam is off."""


@dataclass(frozen=True)
class Frame:
    """What the view shows at one instant.

    Attributes
    ----------
    couch_mm : tuple of float
        Measured couch (table top) displacement (lat, long, vert), mm.
    target_mm : tuple of float or None
        Target relative to the couch top as the tracker sees it (lat, long, vert), mm;
        None while the target is lost.
    beam_on : bool
        Beam permit.
    compensating : bool
        The couch is being driven to compensate.
    """

    couch_mm: Vec3
    target_mm: Vec3 | None
    beam_on: bool
    compensating: bool


def frame_from_row(header: list[str], row: tuple[float, ...]) -> Frame:
    """The frame of one session-log row (columns of ``server.log_format.log_header()``).

    A NaN on any ``<axis>_target_mm`` column means the target is lost (``target_mm`` None).

    Raises
    ------
    KeyError
        A needed column is missing from ``header``.
    """
    values = dict(zip(header, row, strict=True))
    couch = _axes(values, "couch_mm")
    target = _axes(values, "target_mm")
    return Frame(
        couch_mm=couch,
        target_mm=None if any(math.isnan(v) for v in target) else target,
        beam_on=bool(values["beam_on"]),
        compensating=bool(values["compensating"]),
    )


def _axes(values: dict[str, float], field: str) -> Vec3:
    lat, long, vert = (float(values[f"{axis}_{field}"]) for axis in AXES)
    return lat, long, vert


def table_size_m(table: Table) -> Vec3:
    """The table-top box's width (lat), length (long) and thickness (vert), m."""
    return table.width_mm / 1000, table.length_mm / 1000, table.thickness_mm / 1000


def table_top_z_m(table: Table) -> float:
    """Height of the table top surface relative to the isocentre at zero displacement, m."""
    return -table.top_below_isocentre_mm / 1000


def table_position_m(couch_mm: Vec3, table: Table) -> np.ndarray:
    """Centre of the table-top box for a couch displacement (mm), m."""
    centre_z = table_top_z_m(table) - table.thickness_mm / 2000
    return np.asarray(couch_mm) / 1000 + (0.0, 0.0, centre_z)


def couch_marker_position_m(couch_mm: Vec3, table: Table) -> np.ndarray:
    """Couch marker on the table top surface for a couch displacement (mm), m."""
    return np.asarray(couch_mm) / 1000 + (0.0, 0.0, table_top_z_m(table))


def target_position_m(frame: Frame) -> np.ndarray | None:
    """The target in the room, (couch + target) / 1000, m; None while it is lost."""
    if frame.target_mm is None:
        return None
    return (np.asarray(frame.couch_mm) + frame.target_mm) / 1000


def residual_mm(frame: Frame) -> Vec3 | None:
    """Residual target motion in the room, error = target + couch per axis, mm."""
    if frame.target_mm is None:
        return None
    lat, long, vert = (t + c for t, c in zip(frame.target_mm, frame.couch_mm, strict=True))
    return lat, long, vert


def readout_markdown(profile_name: str, frame: Frame) -> str:
    """The GUI panel text: profile, beam and compensation state, residual per axis (mm)."""
    error = residual_mm(frame)
    cells = ["lost"] * 3 if error is None else [f"{e:+.2f}" for e in error]
    return "\n".join(
        [
            f"**profile** `{profile_name}`",
            "",
            f"beam **{'ON' if frame.beam_on else 'OFF'}** · "
            f"{'compensating' if frame.compensating else 'not compensating'}",
            "",
            "| residual (mm) | " + " | ".join(AXES) + " |",
            "|---|---:|---:|---:|",
            "| target + couch | " + " | ".join(cells) + " |",
        ]
    )


def _beam_mesh(table: Table) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (m) and faces of the beam pyramid from the source to the table top level."""
    top_z = table_top_z_m(table)
    half = FIELD_SIZE_M / 2 * (SOURCE_Z_M - top_z) / SOURCE_Z_M
    corners = [(sx * half, sy * half, top_z) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    vertices = np.array([(0.0, 0.0, SOURCE_Z_M), *corners])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [1, 3, 2], [1, 4, 3]])
    return vertices, faces


def _travel_box(profile: Profile) -> tuple[np.ndarray, np.ndarray]:
    """Centre and size (m) of the couch marker's allowed travel (profile ``range_mm``)."""
    lo = np.array([profile.axes[a].range_mm[0] for a in AXES]) / 1000
    hi = np.array([profile.axes[a].range_mm[1] for a in AXES]) / 1000
    return (lo + hi) / 2 + (0.0, 0.0, table_top_z_m(profile.table)), hi - lo


@dataclass(frozen=True)
class SceneHandles:
    """The viser handles one update changes."""

    table: viser.BoxHandle
    couch_marker: viser.IcosphereHandle
    target: viser.IcosphereHandle
    residual: viser.LineSegmentsHandle
    beam: viser.MeshHandle
    label: viser.LabelHandle
    readout: viser.GuiMarkdownHandle


def _build(server: viser.ViserServer, profile: Profile) -> SceneHandles:
    """Add the static scene and the moving parts (at zero displacement, beam off)."""
    scene = server.scene
    scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, position=(0, 0, FLOOR_Z_M))
    scene.add_frame("/isocentre", axes_length=0.1, axes_radius=0.003)
    centre, size = _travel_box(profile)
    scene.add_box("/travel", (120, 160, 220), tuple(size), wireframe=True, position=centre)
    vertices, faces = _beam_mesh(profile.table)
    # No share button: it would tunnel the view out to viser's public share server.
    server.gui.configure_theme(show_share_button=False, show_logo=False, control_width="small")
    server.initial_camera.position = (1.6, -1.8, 0.9)
    server.initial_camera.look_at = (0.0, 0.0, -0.1)
    zero = Frame((0.0, 0.0, 0.0), None, beam_on=False, compensating=False)
    return SceneHandles(
        table=scene.add_box(
            "/couch/table",
            (170, 170, 180),
            table_size_m(profile.table),
            position=table_position_m(zero.couch_mm, profile.table),
        ),
        couch_marker=scene.add_icosphere("/couch/marker", 0.005, (40, 200, 60)),
        target=scene.add_icosphere("/target", 0.008, (230, 30, 30), visible=False),
        residual=scene.add_line_segments(
            "/residual",
            np.zeros((1, 2, 3)),
            (230, 30, 30),
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        ),
        beam=scene.add_mesh_simple(
            "/beam",
            vertices,
            faces,
            color=BEAM_OFF_STYLE[0],
            opacity=BEAM_OFF_STYLE[1],
            side="double",
            cast_shadow=False,
            receive_shadow=False,
        ),
        label=scene.add_label("/beam_label", "beam OFF", position=(0.0, 0.0, 0.4)),
        readout=server.gui.add_markdown(readout_markdown(profile.name, zero)),
    )


def _show(handles: SceneHandles, profile: Profile, frame: Frame) -> None:
    """Move and restyle the handles for one frame."""
    handles.table.position = table_position_m(frame.couch_mm, profile.table)
    handles.couch_marker.position = couch_marker_position_m(frame.couch_mm, profile.table)
    target = target_position_m(frame)
    handles.target.visible = handles.residual.visible = target is not None
    if target is not None:
        handles.target.position = target
        handles.residual.points = np.array([[(0.0, 0.0, 0.0), target]])
    handles.beam.color, handles.beam.opacity = BEAM_ON_STYLE if frame.beam_on else BEAM_OFF_STYLE
    handles.label.text = "beam ON" if frame.beam_on else "beam OFF"
    handles.readout.content = readout_markdown(profile.name, frame)


class CouchScene:
    """viser scene: couch table top moving with the measured couch position, target marker,
    couch marker, residual error line from isocentre to target, beam field lit when the beam
    is on.

    Parameters
    ----------
    profile : Profile
        The couch profile (its name and each axis's travel ``range_mm`` are shown).
    host : str
        Interface the viser server listens on.
    port : int
        Port to try first (viser moves on to the next free one; 0 picks any).
    rate_hz : float
        Scene updates per second, Hz.

    Attributes
    ----------
    frames_sent : int
        Updates applied so far (ticks where ``latest()`` gave a frame).
    handles : SceneHandles or None
        The moving parts, once started.
    """

    def __init__(
        self, profile: Profile, host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 25.0
    ) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self._profile = profile
        self._host = host
        self._port = port
        self._period_s = 1.0 / rate_hz
        self._server: viser.ViserServer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._failing = False
        self.frames_sent = 0
        self.handles: SceneHandles | None = None

    def start(self, latest: Callable[[], Frame | None]) -> None:
        """Start the viser server and the update thread.

        Parameters
        ----------
        latest : callable
            Returns the newest frame, or None when there is none yet; called from the update
            thread at ``rate_hz``.

        Raises
        ------
        RuntimeError
            Already started.
        """
        if self._server is not None:
            raise RuntimeError("scene already started")
        self._server = viser.ViserServer(
            host=self._host, port=self._port, label="couchtrack", verbose=False
        )
        self.handles = _build(self._server, self._profile)
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, args=(self._server, self.handles, latest), name="scene", daemon=True
        )
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int:
        """The port viser actually listens on.

        Raises
        ------
        RuntimeError
            Not started.
        """
        if self._server is None:
            raise RuntimeError("scene not started")
        return self._server.get_port()

    def stop(self) -> None:
        """Stop the update thread and the viser server; does nothing if not running."""
        if self._server is None:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._server.stop()
        self._server = self._thread = None

    def _run(
        self,
        server: viser.ViserServer,
        handles: SceneHandles,
        latest: Callable[[], Frame | None],
    ) -> None:
        deadline = time.perf_counter()
        while not self._stop.is_set():
            self._tick(server, handles, latest)
            deadline = max(deadline + self._period_s, time.perf_counter())
            self._stop.wait(deadline - time.perf_counter())

    def _tick(
        self,
        server: viser.ViserServer,
        handles: SceneHandles,
        latest: Callable[[], Frame | None],
    ) -> None:
        try:
            frame = latest()
            if frame is None:
                return
            with server.atomic():
                _show(handles, self._profile, frame)
        except Exception:
            if not self._failing:
                logger.exception("3D view update failed; retrying every tick")
            self._failing = True
            return
        self._failing = False
        self.frames_sent += 1
