"""``drops view``: a viser server with the 4D scene and its controls (time slider, play/pause at the scene's fps,
canonical toggle, track tail length and count, camera and GT-track toggles). The browser renders the splats
(WebGL), so the server needs no GPU."""

from __future__ import annotations

import contextlib
import errno
import io
import math
import socket
import threading
import time

from drops_core.errors import DropsError
from drops_core.viewer.scene import START_FOV_DEG, FourDScene, SceneOptions

DEFAULT_HOST = "127.0.0.1"  # loopback only; 0.0.0.0 serves every interface
DEFAULT_PORT = 8080
MAX_TRACKS = 2000  # upper end of the "Tracks shown" slider


class PortInUseError(DropsError):
    """The viewer's port is taken."""


def check_port_free(host: str, port: int) -> None:
    """Raise PortInUseError when ``host:port`` cannot be bound (viser would silently move to another port)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUseError(
                    f"port {port} on {host} is in use (another `drops view`?): "
                    f"pick a free one with --port, e.g. --port {port + 1}"
                ) from e
            raise DropsError(f"cannot listen on {host}:{port} ({e.strerror}): check --host") from e


class Viewer:
    """The live viewer: a ViserServer, a FourDScene on it, the GUI and a playback thread."""

    def __init__(
        self,
        data,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        options: SceneOptions | None = None,
        play: bool = True,
    ):
        import viser

        check_port_free(host, port)
        self.data = data
        with contextlib.redirect_stdout(io.StringIO()):  # viser's URL banner: serve() prints ours
            self.server = viser.ViserServer(host=host, port=port, label=f"drops: {data.name}", verbose=False)
        if self.server.get_port() != port:  # lost a race for the port after the check
            self.server.stop()
            raise PortInUseError(f"port {port} on {host} is in use: pick a free one with --port")
        self.server.scene.set_up_direction("+z")
        self.scene = FourDScene(self.server.scene, data, options)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._build_gui(play)
        self._set_initial_camera()
        self._thread = threading.Thread(target=self._play_loop, daemon=True, name="drops-view-playback")
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}/"

    def _build_gui(self, play: bool):
        gui, d, opt = self.server.gui, self.data, self.scene.opt
        gui.add_markdown(f"**{d.name}**: {d.num_gaussians} Gaussians, {d.num_frames} frames at {d.fps:g} fps")
        self.time = gui.add_slider("Frame", min=0, max=max(d.num_frames - 1, 1), step=1, initial_value=0)
        self.playing = gui.add_checkbox("Play", initial_value=play)
        self.time.on_update(lambda _: self._locked(self.scene.set_frame, self.time.value))
        with gui.add_folder("Gaussians"):
            self._toggle("Deformed (frame t)", "deformed", True)
            self._toggle("Canonical model", "canonical", opt.show_canonical)
        with gui.add_folder("3D tracks"):
            self._toggle("Fitted tracks", "tracks", True)
            tail = gui.add_slider(
                "Tail (frames)",
                min=0,
                max=max(d.num_frames - 1, 1),
                step=1,
                initial_value=min(opt.tail, max(d.num_frames - 1, 1)),
            )
            tail.on_update(lambda _: self._locked(self.scene.set_tail, tail.value))
            count = gui.add_slider(
                "Tracks shown",
                min=1,
                max=max(min(d.num_gaussians, MAX_TRACKS), 1),
                step=1,
                initial_value=min(opt.num_tracks, d.num_gaussians),
            )
            count.on_update(lambda _: self._locked(self.scene.set_num_tracks, count.value))
            if d.gt_tracks is not None:
                self._toggle("GT tracks (black)", "gt_tracks", True)
        with gui.add_folder("Cameras"):
            self._toggle("Video camera (orange)", "video", True)
            self._toggle("Test cameras (blue)", "test", True)
            self._toggle("Pre-scan cameras (grey)", "prescan", opt.show_prescan)
        for note in d.notes:
            gui.add_markdown(f"_{note}_")

    def _toggle(self, label: str, key: str, initial: bool):
        box = self.server.gui.add_checkbox(label, initial_value=initial)
        box.on_update(lambda _: self._locked(self.scene.set_visible, key, box.value))
        return box

    def _locked(self, fn, *args):
        with self._lock:
            fn(*args)

    def _set_initial_camera(self):
        pos, look = self.scene.start_view()
        ic = self.server.initial_camera
        ic.position, ic.look_at, ic.up = tuple(pos), tuple(look), (0.0, 0.0, 1.0)
        ic.fov = math.radians(START_FOV_DEG)

    def _play_loop(self):
        """Advance the time slider at the scene's fps while Play is on (looping)."""
        period = 1.0 / max(self.data.fps, 1e-3)
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            next_tick += period
            if self.playing.value and self.data.num_frames > 1:
                self.time.value = (int(self.time.value) + 1) % self.data.num_frames
            self._stop.wait(max(0.0, next_tick - time.perf_counter()))
            if time.perf_counter() - next_tick > 5 * period:  # fell behind (slow client): do not burst
                next_tick = time.perf_counter()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()


def exposure_warning(host: str) -> str | None:
    """A warning when ``host`` serves beyond this machine: the page has no password."""
    import ipaddress

    try:
        local = ipaddress.ip_address(host).is_loopback
    except ValueError:
        local = host == "localhost"
    if local:
        return None
    return (
        f"warning: --host {host} serves the viewer to other machines and the page has no password: anyone who can "
        "reach this port sees the scene (use --host 127.0.0.1 and an SSH tunnel to keep it private)"
    )


def serve(data, host: str, port: int, options: SceneOptions | None = None, play: bool = True, echo=print) -> None:
    """Run the viewer until Ctrl-C."""
    v = Viewer(data, host, port, options, play=play)
    echo(
        f"drops view: {data.name} ({data.num_gaussians} Gaussians, {data.num_frames} frames) at {v.url}  "
        f"(Ctrl-C to stop)"
    )
    warning = exposure_warning(host)
    if warning:
        echo(warning)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        v.stop()
