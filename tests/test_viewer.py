"""The viewer: scene contents and motion server-side, the offscreen PNG, and the page in a real headless browser."""

import base64
import contextlib
import io
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import viser

import planner
from planner.errors import InputError
from planner.planning.result import PlanResult, time_parametrise
from planner.tools.render import D_LIMITS, cloud_colors, render_png
from planner.tools.viewer import show, view_cli, visual_parts
from planner.world.obstacle import Obstacle

CHROMIUM = Path("/usr/bin/chromium")
Q = np.array([0.3, -0.5, 0.0, -2.2, 0.0, 1.8, 0.8])
BROWSER_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",  # WebGL on the CPU: no GPU on CI
    "--enable-unsafe-swiftshader",  # without it chromium warns that the software fallback is going away
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--window-size=1024,768",
]


def _pose(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = x, y, z
    return T


@pytest.fixture(scope="module")
def scene() -> planner.Scene:
    return planner.Scene(
        [
            Obstacle("box", (0.2, 0.3, 0.2), _pose(0.55, 0.25, 0.3), "box1"),
            Obstacle("sphere", (0.1,), _pose(0.45, -0.35, 0.5), "ball"),
        ]
    )


class ExactModel:
    """Stands in for the learned model: D from the exact geometry (no trained model is needed)."""

    def __init__(self, robot: planner.Robot):
        self.robot = robot

    def distance(self, q: np.ndarray, points: np.ndarray) -> np.ndarray:
        return self.robot.exact_distance(q, points)


def _plan(robot: planner.Robot) -> PlanResult:
    q = np.linspace(Q, Q + np.array([1.0, 0.3, 0.0, 0.4, 0.0, -0.3, 0.0]), 6)
    return PlanResult(True, "success", q, time_parametrise(q, robot.velocity_limits), robot.joint_names, 0.05, 0.1)


def _rgb(png: bytes) -> np.ndarray:
    return (matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)


def _robot_pixels(rgb: np.ndarray) -> int:
    """Pixels of the robot's blue (shaded): blue well above red and green."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return int(np.sum((b > r + 60) & (b > g + 25)))


def test_visual_meshes_sit_on_the_collision_meshes(panda):
    parts = visual_parts(panda)
    assert {p.body for p in parts} == set(panda.bodies)  # fingers (behind locked joints) join panda_hand
    assert sum(p.body == "panda_hand" for p in parts) == 3
    for body in panda.bodies_info:  # visual and collision meshes share the body frame: their boxes agree
        visual = np.concatenate([p.mesh.vertices for p in parts if p.body == body.name])
        np.testing.assert_allclose(visual.min(0), body.mesh.vertices.min(0), atol=0.02)
        np.testing.assert_allclose(visual.max(0), body.mesh.vertices.max(0), atol=0.02)


def test_show_names_nodes_and_moves_along_the_plan(panda, scene):
    plan = _plan(panda)
    viewer = show(panda, scene=scene, pointcloud=scene.pointcloud(count=300), plan=plan, port=0)
    try:
        assert viewer.server.get_host() == "127.0.0.1"
        assert viser._messages.ShareUrlRequest not in viewer.server._websock_server._incoming_handlers  # no relay
        names = set(viewer.nodes)
        assert {f"/robot/{b}" for b in panda.bodies} | {"/obstacles/box1", "/obstacles/ball", "/pointcloud"} <= names
        assert "/plan/tool_path" in names
        np.testing.assert_allclose(viewer.q, plan.q[0])
        t = 0.5 * (plan.t[2] + plan.t[3])
        viewer.set_time(t)
        np.testing.assert_allclose(viewer.q, 0.5 * (plan.q[2] + plan.q[3]), atol=1e-12)
        T = panda.body_poses(viewer.q)[-1]
        np.testing.assert_allclose(viewer.nodes["/robot/panda_hand"].position, T[:3, 3], atol=1e-6)
        viewer.play.value = True  # the play thread advances the slider, and the slider moves the robot
        time.sleep(0.5)
        viewer.play.value = False
        time.sleep(0.2)  # a frame the thread had begun lands before we look
        assert 0 < viewer.time_slider.value <= plan.t[-1]
        np.testing.assert_allclose(viewer.q, [np.interp(viewer.time_slider.value, plan.t, x) for x in plan.q.T])
    finally:
        viewer.close()


def _own_addresses() -> list[str]:
    """This machine's IPv4 addresses other than loopback: its name's, and the one its default route leaves from."""
    addresses = {a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe, contextlib.suppress(OSError):
        probe.connect(("10.255.255.255", 9))  # a UDP connect only picks the route; nothing is sent
        addresses.add(probe.getsockname()[0])
    return sorted(a for a in addresses if not a.startswith("127."))


def test_show_listens_on_loopback_only(panda):
    viewer = show(panda, Q, port=0)
    try:
        port = viewer.server.get_port()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=10) as page:
            assert page.status == 200
        for address in _own_addresses():
            with pytest.raises(OSError), socket.create_connection((address, port), timeout=2):
                pass
    finally:
        viewer.close()


def test_show_reuses_its_server_and_clears_it(panda, scene, tmp_path):
    first = show(panda, Q, scene=scene, port=0)
    try:
        path = _plan(panda).save(tmp_path / "plan.json")
        second = show(panda, port=first.server.get_port(), plan=path)
        assert second.server is first.server
        assert first.server.scene.get_handle_by_name("/obstacles/box1") is None
        assert second.server.scene.get_handle_by_name("/robot/panda_link3") is not None
    finally:
        second.close()


def test_show_refuses_bad_input(panda, scene):
    with pytest.raises(InputError, match="shape"):
        show(panda, np.zeros(3), port=0)
    bad = _plan(panda)
    bad.joint_names = [f"j{i}" for i in range(panda.n)]
    with pytest.raises(InputError, match="joints"):
        show(panda, plan=bad, port=0)
    with pytest.raises(InputError, match="Obstacle"):
        show(panda, Q, scene=[np.eye(4)], port=0)
    viewer = show(panda, Q, port=0)
    try:
        with pytest.raises(InputError, match="NaN"):
            viewer.set_pointcloud(np.full((4, 3), np.nan))
    finally:
        viewer.close()


def test_render_png_draws_robot_obstacles_and_coloured_cloud(panda, scene, tmp_path):
    cloud = scene.pointcloud(count=400)
    path = tmp_path / "scene.png"
    data = render_png(panda, Q, scene, cloud, path=path, model=ExactModel(panda), plan=_plan(panda), size=(640, 480))
    assert path.read_bytes() == data
    rgb = _rgb(data)
    assert rgb.shape == (480, 640, 3)
    assert _robot_pixels(rgb) > 2000
    assert np.sum((rgb[..., 0] > rgb[..., 2] + 80) & (rgb[..., 1] > 80)) > 500  # the orange obstacles
    assert cloud_colors(np.array([D_LIMITS[0] - 1, D_LIMITS[1] + 1])).tolist()[0][0] > 150  # close is red


def test_notebook_fallback_is_a_png(panda, scene):
    viewer = show(panda, Q, scene=scene, port=0)
    try:
        image = viewer.notebook_fallback()
        assert image.data[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        viewer.close()


def test_view_cli_png(panda, tmp_path, capsys):
    plan = _plan(panda).save(tmp_path / "plan.json")
    out = tmp_path / "view.png"
    assert view_cli(plan, planner.resources.problems_dir() / "simple.yaml", png=out) == 0
    assert _robot_pixels(_rgb(out.read_bytes())) > 1000
    assert str(out) in capsys.readouterr().out
    with pytest.raises(InputError, match="could not read plan"):
        view_cli(tmp_path / "missing.json", png=out)


class _Page:
    """A headless chromium page driven over the DevTools protocol (the websockets client that viser brings)."""

    def __init__(self, profile: str):
        from websockets.sync.client import connect

        self.process = subprocess.Popen(
            [str(CHROMIUM), *BROWSER_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        port_file = Path(profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.is_file() and len(port_file.read_text().split()) == 2):
            if time.monotonic() > deadline or self.process.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = port_file.read_text().split()[0]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as reply:
            target = next(t for t in json.load(reply) if t["type"] == "page")
        self.socket = connect(target["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
        self.calls = 0

    def call(self, method: str, **params) -> dict:
        self.calls += 1
        self.socket.send(json.dumps({"id": self.calls, "method": method, "params": params}))
        while True:
            reply = json.loads(self.socket.recv(timeout=30))
            if reply.get("id") == self.calls:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def wait_for(self, expression: str, timeout: float) -> float:
        """Seconds until the expression is truthy in the page."""
        start = time.perf_counter()
        while not self.evaluate(expression):
            if time.perf_counter() - start > timeout:
                raise TimeoutError(f"page never satisfied {expression}")
            time.sleep(0.1)
        return time.perf_counter() - start

    def close(self) -> None:
        self.socket.close()
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


SCENE_NAMES = "Object.keys(window.__viserSceneTree ? window.__viserSceneTree.getState() : {})"
RENDERED = "window.__viserTestpoints"


@pytest.mark.skipif(
    not CHROMIUM.is_file(), reason="needs Debian's chromium at /usr/bin/chromium (apt-get install chromium)"
)
def test_browser_renders_the_scene(panda, scene, tmp_path):
    cloud = scene.pointcloud(count=500)
    planner.tools.viewer._visual_parts.clear()  # time a cold start: visual meshes read from their files
    start = time.perf_counter()
    plan = _plan(panda)
    viewer = show(panda, Q, scene=scene, pointcloud=cloud, plan=plan, model=ExactModel(panda), port=0)
    startup = time.perf_counter() - start
    profile = tempfile.mkdtemp(prefix="chromium-")
    page = None
    try:
        page = _Page(profile)
        page.call("Emulation.setDeviceMetricsOverride", width=1024, height=768, deviceScaleFactor=1, mobile=False)
        navigated = time.perf_counter()
        page.call("Page.navigate", url=viewer.url)
        expected = [f"/robot/{b}" for b in panda.bodies] + ["/obstacles/box1", "/obstacles/ball", "/pointcloud"]
        first_scene = page.wait_for(f"{json.dumps(expected)}.every(n => {SCENE_NAMES}.includes(n))", timeout=40)
        first_frame = page.wait_for(f"{RENDERED} && {RENDERED}.rendererInfo.render.triangles > 100000", timeout=20)
        assert viewer.server.get_clients(), "the page never connected to the viewer"
        webgl = page.evaluate(
            "(() => { const c = document.createElement('canvas').getContext('webgl2');"
            " return c.getParameter(c.getExtension('WEBGL_debug_renderer_info').UNMASKED_RENDERER_WEBGL); })()"
        )
        page.evaluate("document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
        deadline = time.perf_counter() + 20
        while True:  # the scene fades in after its first frame: screenshot until the robot shows (or time is up)
            png = base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"])
            rgb = _rgb(png)
            if _robot_pixels(rgb) > 2000 or time.perf_counter() > deadline:
                break
            time.sleep(0.5)
        shown = time.perf_counter() - navigated
        (tmp_path / "viewer.png").write_bytes(png)
        background = np.median(rgb.reshape(-1, 3), axis=0)
        differing = np.mean(np.abs(rgb - background).sum(-1) > 30)
        assert differing > 0.02, f"only {differing:.1%} of the page differs from its background"
        assert _robot_pixels(rgb) > 2000, "no robot-coloured pixels"

        viewer.set_time(plan.t[-1])  # the page follows the plan: the hand moves to the goal there too
        hand = panda.body_poses(plan.q[-1])[-1, :3, 3]
        page.wait_for(
            f"(p => p && Math.hypot(p.x - {hand[0]}, p.y - {hand[1]}, p.z - {hand[2]}) < 1e-4)"
            "(window.__viserMutable.nodeRefFromName['/robot/panda_hand']?.position)",
            timeout=10,
        )

        big = np.random.default_rng(0).uniform([-0.6, -0.6, 0.0], [0.9, 0.6, 1.0], size=(10_000, 3))
        start = time.perf_counter()
        viewer.model = None  # the viewer's own cost: the stand-in model's exact distances are not the learned D
        viewer.set_pointcloud(big)
        sent = time.perf_counter() - start
        drawn = page.wait_for(f"{RENDERED}.rendererInfo.render.points >= 10000", timeout=20) + sent
        print(
            f"\nviewer timings: show() {startup:.2f} s; page to full scene tree {first_scene:.2f} s, to first frame "
            f"{first_scene + first_frame:.2f} s, to the robot in a screenshot {shown:.2f} s (from navigate); "
            f"10,000 points: set_pointcloud {sent * 1e3:.0f} ms, drawn in the browser after {drawn:.2f} s; "
            f"WebGL: {webgl}; screenshot {tmp_path / 'viewer.png'}"
        )
    finally:
        if page is not None:
            page.close()
        shutil.rmtree(profile, ignore_errors=True)
        viewer.close()
