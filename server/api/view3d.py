"""The live 3D view of the manipulator (viser), fed from the newest sample of a session or a stored run.

Three layers, each usable alone:

- **Geometry** (pure numpy, no viser) is the core's :mod:`softpneu.geometry`: the chain of
  ``chain_terms``, a smooth centre line along it and the tube swept along that.
- **Scene** (:class:`Scene`): the drawing in a ``viser.ViserServer``: translucent body tube,
  the chambers inside it coloured by pressure, the tip frame, a ghost of the setpoint pose and
  the tip force ``f0`` as an arrow.
- **Service** (:class:`View3D`): a viser server on 127.0.0.1 (own port: ``SOFTPNEU_VIEW3D_PORT``,
  default a free one), started on first use, and a thread that redraws the scene at about 30 Hz
  from the same ``Session.latest()`` the websocket stream sends (live), or from a stored run's
  samples at a chosen time (replay). Nothing is drawn while no viewer is connected.

``mount_view3d(app)`` adds ``GET``/``PUT /api/view3d`` and the reverse proxy of viser under
``/viser/`` (``server/api/proxy.py``) to the app; the page embeds ``/viser/`` in an iframe.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from fastapi import Depends, FastAPI, Request
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from softpneu.geometry import (
    centreline,
    chamber_angles,
    joint_rotation,
    polyline_length,
    pose_from_sample,
    tube_mesh,
    tube_vertices,
)
from softpneu.params import Params, preset
from softpneu.server.errors import Conflict, FieldError, NotFound

__all__ = ["Body", "PORT_ENV", "RATE", "Scene", "View3D", "mount_view3d", "pressure_colour", "rest_sample"]

log = logging.getLogger("softpneu.view3d")

#: Environment variable: the viser server's loopback port (unset or 0: a free port).
PORT_ENV = "SOFTPNEU_VIEW3D_PORT"
#: Redraw rate of the 3D view (Hz), the stream's rate.
RATE = 30.0
#: Drawing choices the model does not fix: the body's outer radius and a chamber's radius, in units of
#: the chamber offset ``r`` (the distance of a chamber's centroid from the section centre).
BODY_RADIUS = 2.0
CHAMBER_RADIUS = 0.55
#: Vertices around the body tube and around a chamber.
BODY_SIDES, CHAMBER_SIDES = 20, 12
#: Length of the tip force arrow per unit of f0 (m per model force unit).
ARROW_PER_FORCE = 0.01
#: The preset drawn at rest before any session exists (the sim rig's default, ``server/rigs.py``).
REST_PRESET = "paper-sim"


# -- drawing ------------------------------------------------------------------------------------------
def pressure_colour(P: float, Patm: float, P_full: float) -> tuple[int, int, int]:
    """Blue at atmospheric pressure through white to red at ``P_full`` (clipped); grey if unknown."""
    if not math.isfinite(P):
        return (150, 150, 150)
    x = min(1.0, max(0.0, (P - Patm) / max(P_full - Patm, 1e-9)))
    lo, mid, hi = np.array([40, 90, 220]), np.array([235, 235, 235]), np.array([215, 30, 30])
    c = lo + (mid - lo) * (x / 0.5) if x < 0.5 else mid + (hi - mid) * ((x - 0.5) / 0.5)
    return tuple(int(round(v)) for v in c)  # type: ignore[return-value]


def _wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation matrix."""
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0, R[1, 0] - R[0, 1])
    return (w, x, y, z)


# -- what the scene needs of a run's parameters ---------------------------------------------------------
@dataclass(frozen=True)
class Body:
    """The drawing's parameters: geometry from ``Params``, the colour scale's full pressure."""

    n: int
    l_T: float
    r: float
    Patm: float
    P_full: float
    f0: float
    tip_mass: float
    spatial: bool

    @classmethod
    def of(cls, params: Params, spatial: bool) -> Body:
        """``P_full``: the static pressure that holds the largest accepted setpoint (theta* = pi/2)."""
        P_full = params.P0
        try:
            from softpneu.equilibrium import equilibrium

            P_full = max(P_full, equilibrium(params, spatial, math.pi / 2).peak_pressure)
        except Exception as exc:  # noqa: BLE001 - a colour scale is not worth failing the view for
            log.debug("no static pressure for the colour scale: %s", exc)
        if not math.isfinite(P_full) or P_full <= params.Patm:
            P_full = params.Patm + 1.0
        return cls(n=params.n, l_T=params.l_T, r=params.r, Patm=params.Patm, P_full=P_full, f0=params.f0,
                   tip_mass=params.tip_mass, spatial=spatial)


def params_of_run(run: dict[str, Any]) -> Params:
    """``Params`` from a stored run's ``parameters`` (JSON: infinities as strings)."""
    known = set(Params.names())
    vals: dict[str, Any] = {}
    for k, v in (run.get("parameters") or {}).items():
        if k not in known:
            continue
        if isinstance(v, str) and v in ("inf", "-inf"):
            v = float(v)
        vals[k] = v
    try:
        return Params(**vals)
    except Exception as exc:  # noqa: BLE001 - a run of an older version: draw with the defaults
        log.debug("run %s: parameters not usable for the view (%s)", run.get("id"), exc)
        return Params()


# -- the scene -----------------------------------------------------------------------------------------
class Scene:
    """The manipulator in a viser scene; :meth:`draw` updates it for one sample."""

    def __init__(self, server: Any) -> None:
        self.server = server
        self.scene = server.scene
        self.body: Body | None = None
        self._h: dict[str, Any] = {}
        self._ghost_key: tuple[float, float] | None = None
        self._ghost_tip: list[float] | None = None
        self.scene.set_up_direction("+z")
        # No HDRI environment map and no shadows: in a software-rendered browser (headless, no GPU) the
        # map's prefiltering and the shadow passes block the page's main thread for seconds.
        self.scene.configure_environment_map(None)
        self.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.scene.add_light_ambient("/light/ambient", intensity=1.2)
        self.scene.add_light_directional("/light/key", intensity=1.5, wxyz=_wxyz(joint_rotation(0.6, 0.5)),
                                         cast_shadow=False)
        self.scene.add_grid("/grid", width=0.3, height=0.3, cell_size=0.01, section_size=0.05,
                            plane="xy", position=(0.0, 0.0, 0.0))
        self.scene.add_frame("/base", axes_length=0.02, axes_radius=0.0008, origin_radius=0.0015)
        cam = server.initial_camera
        cam.position = (0.11, -0.17, 0.115)
        cam.look_at = (0.02, 0.0, 0.06)
        cam.fov = math.radians(50.0)
        cam.near = 0.002
        server.gui.main_panel.minimize()  # the page has its own controls

    def _set_body(self, body: Body) -> None:
        """(Re)create the meshes when the geometry changes (another run, another plant)."""
        for h in self._h.values():
            h.remove()
        self._h = {}
        self._ghost_key = None
        self.body = body
        sc = self.scene
        pts, frames = centreline(np.zeros(2 * body.n if body.spatial else body.n), body.n, body.l_T)
        v, f = tube_mesh(pts, frames, BODY_RADIUS * body.r, BODY_SIDES)
        self._h["ghost"] = sc.add_mesh_simple("/ghost", v, f, color=(110, 190, 110), opacity=0.25,
                                              cast_shadow=False, receive_shadow=False)
        self._h["body"] = sc.add_mesh_simple("/body", v, f, color=(200, 205, 215), opacity=0.35,
                                             cast_shadow=False, receive_shadow=False, side="double")
        for k, _ in enumerate(chamber_angles(body.spatial)):
            v, f = tube_mesh(pts, frames, CHAMBER_RADIUS * body.r, CHAMBER_SIDES)
            self._h[f"chamber{k + 1}"] = sc.add_mesh_simple(f"/chamber{k + 1}", v, f, color=(40, 90, 220),
                                                            cast_shadow=False, receive_shadow=False)
        self._h["tip"] = sc.add_frame("/tip", axes_length=0.015, axes_radius=0.0006, origin_radius=0.001)
        self._h["force"] = sc.add_arrows("/force", np.zeros((1, 2, 3), np.float32), (230, 120, 0),
                                         shaft_radius=0.0008, head_radius=0.002, head_length=0.004,
                                         visible=False)

    def draw(self, body: Body, sample: dict[str, float]) -> dict[str, Any]:
        """Show one sample (``theta, gamma, theta_ref, gamma_ref, P1, P2``); returns what was drawn."""
        if body != self.body:
            self._set_body(body)
        g = sample.get
        q, phi = pose_from_sample(g("theta", 0.0), g("gamma", 0.0), body.n, body.spatial)
        pts, frames = centreline(q, body.n, body.l_T, phi)
        pressures = [g("P1", body.Patm), g("P2", body.Patm), body.Patm] if body.spatial else [g("P1", body.Patm)]
        colours = [pressure_colour(float(P), body.Patm, body.P_full) for P in pressures]
        tip, tip_R = pts[-1], frames[-1]
        ghost_key = (g("theta_ref", 0.0), g("gamma_ref", 0.0))
        with self.server.atomic():
            self._h["body"].vertices = tube_vertices(pts, frames, BODY_RADIUS * body.r, BODY_SIDES)
            if ghost_key != self._ghost_key:  # the setpoint changes rarely: redraw its ghost only then
                q_ref, phi_ref = pose_from_sample(ghost_key[0], ghost_key[1], body.n, body.spatial)
                gp, gf = centreline(q_ref, body.n, body.l_T, phi_ref)
                self._h["ghost"].vertices = tube_vertices(gp, gf, BODY_RADIUS * body.r, BODY_SIDES)
                self._ghost_key, self._ghost_tip = ghost_key, [float(x) for x in gp[-1]]
            for k, (ang, col) in enumerate(zip(chamber_angles(body.spatial), colours, strict=True)):
                h = self._h[f"chamber{k + 1}"]
                off = (body.r * math.cos(ang), body.r * math.sin(ang))
                h.vertices = tube_vertices(pts, frames, CHAMBER_RADIUS * body.r, CHAMBER_SIDES, off)
                if tuple(h.color) != col:
                    h.color = col
            self._h["tip"].position = tuple(tip)
            self._h["tip"].wxyz = _wxyz(tip_R)
            force = self._h["force"]
            if body.f0 != 0.0:  # along +z, the rest axis, with a fixed direction (docs/model.md)
                force.points = np.array([[tip, tip + (0.0, 0.0, ARROW_PER_FORCE * body.f0)]], np.float32)
                force.visible = True
            elif force.visible:
                force.visible = False
        return dict(t=g("t"), theta=g("theta"), gamma=g("gamma"), tip=[float(x) for x in tip],
                    ghost_tip=self._ghost_tip, colours=[list(c) for c in colours], length=polyline_length(pts),
                    P=[float(P) for P in pressures], f0=body.f0)


# -- the service -----------------------------------------------------------------------------------------
_DRAWN = ("t", "theta", "gamma", "theta_ref", "gamma_ref", "P1", "P2")
#: A replayed run is held in memory decimated to at most this many samples.
REPLAY_MAX_SAMPLES = 20_000


def _look(sample: dict[str, float]) -> tuple:
    """What the picture shows of a sample, to the resolution one can see: a sample that looks the same as
    the last one drawn is not sent again (at rest, nothing is sent). 1e-4 rad moves the tip by 0.01 mm."""
    def q(x: float | None, step: float) -> int | None:
        return None if x is None or not math.isfinite(x) else round(x / step)

    g = sample.get
    return (q(g("theta"), 1e-4), q(g("gamma"), 1e-4), q(g("theta_ref"), 1e-4), q(g("gamma_ref"), 1e-4),
            q(g("P1"), 0.01), q(g("P2"), 0.01))


def rest_sample(body: Body) -> dict[str, float]:
    """The manipulator at rest: straight up (theta = gamma = 0, as is its setpoint), every chamber at
    atmospheric pressure; no ``t`` (no session time: the drawn pose's ``t`` is null)."""
    return dict(theta=0.0, gamma=0.0, theta_ref=0.0, gamma_ref=0.0, P1=body.Patm, P2=body.Patm)


class View3D:
    """The viser server of one app and the thread that keeps its scene on the watched source.

    Sources: ``live`` (a session; ``None``: the newest running one), or ``replay`` (a stored run
    at time ``t``). The viser server is started by :meth:`ensure_started` (the proxy and the API
    call it), so an app that never shows the view never starts one.
    """

    def __init__(self, sessions: Any, store: Any, port: int | None = None, rate: float = RATE) -> None:
        self.sessions = sessions
        self.store = store
        self.port_wanted = int(os.environ.get(PORT_ENV) or 0) if port is None else port
        self.rate = rate
        self.server: Any = None
        self.scene: Scene | None = None
        self.source: dict[str, Any] = dict(kind="live", session=None)
        self.pose: dict[str, Any] | None = None
        self.updates = 0
        self.busy_s = 0.0  # thread time spent drawing (the benchmark's figure)
        self._replay: dict[str, Any] | None = None  # run, body, t array, rows
        self._bodies: dict[int, Body] = {}  # by session id (0: the body at rest before any session)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._dirty = threading.Event()
        self._thread: threading.Thread | None = None

    # lifecycle
    @property
    def port(self) -> int | None:
        return self.server.get_port() if self.server is not None else None

    def ensure_started(self) -> int:
        """Start the viser server (127.0.0.1) and the redraw thread if not yet; the server's port."""
        with self._lock:
            if self._stop.is_set():  # a request that arrives while the app shuts down starts nothing
                raise Conflict(("path",), "the server is shutting down")
            if self.server is None:
                import viser

                with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner with its URLs
                    self.server = viser.ViserServer(host="127.0.0.1", port=self.port_wanted, verbose=False)
                self.server.gui.configure_theme(show_logo=False, show_share_button=False, dark_mode=False)
                self.scene = Scene(self.server)
                self.server.on_client_connect(lambda _client: self._dirty.set())
                self._thread = threading.Thread(target=self._run, name="softpneu-view3d", daemon=True)
                self._thread.start()
            return self.server.get_port()

    def stop(self) -> None:
        with self._lock:
            self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
            self.server = None

    # sources
    def watch(self, session: int | None) -> None:
        """Follow a live session (``None``: the newest running one)."""
        if session is not None and self.sessions.get(session) is None:
            raise NotFound(("body", "session"), f"no live session {session}")
        with self._lock:
            self.source = dict(kind="live", session=session)
            self._replay = None
        self._dirty.set()

    def replay(self, run_id: int, t: float) -> dict[str, Any]:
        """Show stored run ``run_id`` at time ``t`` (the nearest sample at or before it)."""
        rep = self._replay
        if rep is None or rep["run"] != run_id:
            run = self.store.get_run(run_id)
            if run is None:
                raise NotFound(("body", "run"), f"no run {run_id}")
            have = run.get("channels") or []
            chans = [c for c in _DRAWN if c in have]
            if "t" not in chans or "theta" not in chans:
                raise FieldError(("body", "run"), f"run {run_id} has no theta samples")
            count = int(run.get("samples") or run.get("ticks") or 0)
            every = max(1, math.ceil(count / REPLAY_MAX_SAMPLES)) if count else 1
            data = self.store.samples(run_id, chans, every)
            if data.shape[0] == 0:
                raise FieldError(("body", "run"), f"run {run_id} has no samples")
            body = Body.of(params_of_run(run), run.get("plant") == "spatial")
            rep = dict(run=run_id, body=body, chans=chans, data=data, t=data[:, 0])
        k = int(np.clip(np.searchsorted(rep["t"], t, side="right") - 1, 0, rep["t"].shape[0] - 1))
        with self._lock:
            self._replay = rep
            self.source = dict(kind="replay", run=run_id, t=float(t), index=k,
                               t_min=float(rep["t"][0]), t_max=float(rep["t"][-1]))
        self._dirty.set()
        return self.source

    def status(self) -> dict[str, Any]:
        return dict(started=self.server is not None, port=self.port, path="/viser/", rate=self.rate,
                    source=dict(self.source), clients=len(self.server.get_clients()) if self.server else 0,
                    updates=self.updates, busy_s=round(self.busy_s, 6), pose=self.pose)

    # the redraw thread
    def _current(self) -> tuple[Body, dict[str, float], Any] | None:
        """What to draw now: the body, the sample and a key that changes when the picture would."""
        with self._lock:  # the source and its replay data change together
            src, rep = self.source, self._replay
        if src["kind"] == "replay":
            if rep is None:
                return None
            sample = dict(zip(rep["chans"], map(float, rep["data"][src["index"]]), strict=True))
            return rep["body"], sample, ("r", rep["run"], _look(sample))
        session = self.sessions.get(src["session"]) if src["session"] is not None else self._newest()
        if session is None:  # before any session: the manipulator at rest (straight, chambers at Patm)
            body = self._rest_body()
            return body, rest_sample(body), ("rest",)
        body = self._bodies.get(session.id)
        if body is None:  # once per session: the colour scale needs an equilibrium solve
            body = self._bodies[session.id] = Body.of(session.spec.params, session.spec.spatial)
        _seq, row = session.latest()  # the stream's own newest sample: no second sampling path
        if row is None:  # started, no tick yet: its manipulator at rest
            return body, rest_sample(body), ("s", session.id, "rest")
        sample = dict(zip(session.channels, map(float, row), strict=False))
        return body, sample, ("s", session.id, _look(sample))

    def _rest_body(self) -> Body:
        """The body drawn before any session: the sim rig's default preset, planar (solved once)."""
        if self._bodies.get(0) is None:
            self._bodies[0] = Body.of(preset(REST_PRESET), False)
        return self._bodies[0]

    def _newest(self) -> Any:
        active = [s for s in self.sessions.list(active_only=True)]
        if active:
            return max(active, key=lambda s: s.id)
        every = self.sessions.list()
        return max(every, key=lambda s: s.id) if every else None

    def _run(self) -> None:
        period = 1.0 / self.rate
        last_key: Any = None
        next_t = time.monotonic()
        while not self._stop.is_set():
            if self._dirty.is_set():
                self._dirty.clear()
                last_key = None
            try:
                if self.server is not None and self.server.get_clients():
                    cur = self._current()
                    if cur is not None and cur[2] != last_key:
                        t0 = time.thread_time()
                        self.pose = self.scene.draw(cur[0], cur[1])  # type: ignore[union-attr]
                        self.busy_s += time.thread_time() - t0
                        self.updates += 1
                        last_key = cur[2]
            except Exception:  # noqa: BLE001 - the view must never take the server down
                log.exception("3D view update failed")
                last_key = None
            next_t += period
            now = time.monotonic()
            if next_t < now:
                next_t = now
            self._dirty.wait(next_t - now)


# -- API -------------------------------------------------------------------------------------------------
def _no_text(v: Any) -> Any:
    if isinstance(v, (str, bytes, bool)):
        raise ValueError("must be an integer")
    return v


class ViewSourceIn(BaseModel):
    """What the 3D view shows: a live session (``session``; none: the newest running one) or a
    stored run at time ``t`` (``run`` and ``t``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"not": {  # either session or run, not both
        "required": ["session", "run"], "properties": {"session": {"type": "integer"}, "run": {"type": "integer"}}}})
    # JSON's exact integers (1.0 is one, as JSON Schema has it); a string of digits is not one
    session: Annotated[int, Field(ge=1, le=2**53), BeforeValidator(_no_text)] | None = None
    run: Annotated[int, Field(ge=1, le=2**53), BeforeValidator(_no_text)] | None = None
    t: Annotated[float, Field(ge=0, le=1e9, allow_inf_nan=False)] = 0.0


def _view(request: Request) -> View3D:
    return request.app.state.view3d


def mount_view3d(app: FastAPI, require_token: Callable[..., None], token_ok: Callable[..., bool]) -> FastAPI:
    """Add the 3D view to ``app``: the service in its lifespan, ``/api/view3d`` and the ``/viser/`` proxy."""
    from softpneu.server.api.proxy import mount_viser_proxy

    inner = app.router.lifespan_context

    @asynccontextmanager
    async def lifespan(a: FastAPI):
        async with inner(a) as state:
            a.state.view3d = View3D(a.state.sessions, a.state.store)
            try:
                yield state
            finally:
                import anyio

                await anyio.to_thread.run_sync(a.state.view3d.stop)

    app.router.lifespan_context = lifespan

    @app.get("/api/view3d", tags=["view"])
    def view3d_status(request: Request) -> dict[str, Any]:
        """The 3D view: viser's port (loopback; the page uses the proxy at ``/viser/``), what it shows,
        connected viewers, updates drawn and the last pose drawn."""
        return _view(request).status()

    @app.put("/api/view3d", dependencies=[Depends(require_token)], tags=["view"])
    def view3d_source(body: ViewSourceIn, request: Request) -> dict[str, Any]:
        """Choose what the 3D view shows: ``{"session": id}`` (live; ``{}``: the newest running session) or
        ``{"run": id, "t": s}`` (replay of a stored run at time ``t``, the sample at or before it)."""
        view = _view(request)
        view.ensure_started()
        if body.run is not None:
            if body.session is not None:
                raise FieldError(("body", "session"), "give either session or run")
            view.replay(body.run, body.t)
        else:
            view.watch(body.session)
        return view.status()

    mount_viser_proxy(app, _view, token_ok)
    return app
