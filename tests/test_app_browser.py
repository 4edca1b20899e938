"""End to end in a real headless browser: `maskcontrol app` on the tiny model in a subprocess, driven by
Debian's chromium through Playwright: type a prompt, click a path on the floor-plan canvas, generate, wait for
the video and the downloads, check the downloaded control matches the clicks, and see a bad input's one-line
error.

Screenshots go to $MASKCONTROL_SCREENSHOTS (default: the test's tmp_path). Skipped when chromium or playwright
is missing, unless MASKCONTROL_REQUIRE_BROWSER=1 (CI), where that is a failure.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from servers import free_port, running_cli_server

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
CHROMIUM = os.environ.get("MASKCONTROL_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    # WebGL in software (no GPU here), for the 3D preview; chromium refuses SwiftShader WebGL unless told.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SERVER_START_S = 240
GENERATE_S = 300


def _require_browser():
    """The playwright module, or skip (fail under MASKCONTROL_REQUIRE_BROWSER=1) with the reason."""
    required = os.environ.get("MASKCONTROL_REQUIRE_BROWSER", "") not in ("", "0")
    missing = None
    if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
        missing = f"chromium not found at {CHROMIUM} (apt-get install chromium chromium-driver)"
    try:
        import playwright.sync_api as playwright
    except ImportError:
        missing = missing or "the playwright package is not installed (pip install playwright)"
        playwright = None
    if missing:
        if required:
            pytest.fail(f"MASKCONTROL_REQUIRE_BROWSER=1 but {missing}")
        pytest.skip(missing)
    return playwright


@pytest.fixture(scope="module")
def playwright_api():
    """Checked first, so a machine without a browser skips before any model is built."""
    return _require_browser()


@pytest.fixture(scope="module")
def app_server(playwright_api, tiny_model_dir, tmp_path_factory):
    """The app on a free loopback port, serving the tiny model; yields its URL."""
    root = tmp_path_factory.mktemp("app_server")
    port = free_port()
    env = dict(
        os.environ,
        GRADIO_ANALYTICS_ENABLED="False",
        GRADIO_TEMP_DIR=str(root / "gradio"),
        OMP_NUM_THREADS="1",
        PYTHONUNBUFFERED="1",
    )
    url = f"http://127.0.0.1:{port}/"
    arguments = ["app", "--model", str(tiny_model_dir), "--port", str(port), "--examples", str(EXAMPLES)]
    with running_cli_server(
        arguments, url, root / "server.log", env=env, cwd=root, timeout_s=SERVER_START_S, poll_s=0.5
    ):
        yield url


def _preview_drawn_pixels(page, timeout_s: float = 60.0) -> int:
    """Pixels of the 3D preview's canvas that differ from its flat background, once the viewer has drawn."""
    from PIL import Image

    canvas = page.locator("#preview canvas").first
    canvas.wait_for(state="visible")
    deadline = time.monotonic() + timeout_s
    while True:
        image = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB"), dtype=np.int16)
        background = np.median(image.reshape(-1, 3), axis=0)
        drawn = int((np.abs(image - background).sum(axis=-1) > 60).sum())
        if drawn > 200 or time.monotonic() > deadline:
            return drawn
        time.sleep(1.0)


@pytest.fixture
def screenshots(tmp_path) -> Path:
    folder = Path(os.environ.get("MASKCONTROL_SCREENSHOTS") or tmp_path / "screenshots")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.fixture
def page(playwright_api, app_server, tmp_path, screenshots, request):
    with playwright_api.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"),
            executable_path=CHROMIUM,
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1400, "height": 1300},
            accept_downloads=True,
        )
        try:
            page = context.new_page()
            page.set_default_timeout(60_000)
            page.goto(app_server, wait_until="domcontentloaded")
            page.locator("#canvas img").wait_for(state="visible")
            yield page
            page.screenshot(path=str(screenshots / f"last_{request.node.name}.png"), full_page=True)
        finally:
            context.close()


# The clicks, in canvas pixels of the 500 x 500 floor plan (50 px per metre, origin at (250, 400), +x left),
# and the floor points they mean: a path 1 m forward, then forward-left.
CLICKS = [(250, 400), (250, 350), (225, 300)]
POINTS_XZ = [(0.0, 0.0), (0.0, 1.0), (0.5, 2.0)]
TOLERANCE_M = 0.05  # a pixel or two of display rounding


def _click_canvas(page, u: float, v: float) -> None:
    image = page.locator("#canvas img")
    # The floor plan is an image the page loads after the layout: wait until it has its size.
    page.wait_for_function(
        "() => { const i = document.querySelector('#canvas img');"
        " return i && i.complete && i.naturalWidth > 0; }"
    )
    box = image.bounding_box()
    natural = page.evaluate("() => document.querySelector('#canvas img').naturalWidth")
    scale = box["width"] / natural
    before = image.get_attribute("src")
    image.click(position={"x": u * scale, "y": v * scale})
    page.wait_for_function("(s) => document.querySelector('#canvas img').src !== s", arg=before)


def test_draw_path_generate_and_download(page, screenshots, app_server):
    page.screenshot(path=str(screenshots / "01_loaded.png"), full_page=True)
    page.locator("#prompt textarea").fill("a person walks forward and turns left")
    length = page.locator("#length input")
    length.fill("60")
    length.press("Tab")
    page.locator("#mode label", has_text="path").click()
    for count, (u, v) in enumerate(CLICKS, start=1):
        _click_canvas(page, u, v)
        page.wait_for_function(
            "(n) => (document.querySelector('#points').innerText.match(/pelvis/g) || []).length >= n",
            arg=count,
        )
    assert page.locator("#points").inner_text().count("pelvis") == len(CLICKS)
    page.screenshot(path=str(screenshots / "02_path_drawn.png"), full_page=True)

    page.locator("#generate").click()
    page.locator("#video video").wait_for(state="attached", timeout=GENERATE_S * 1000)
    page.locator("#downloads a[href$='control.json']").first.wait_for(timeout=60_000)
    page.locator("#top-view img").wait_for(state="visible")
    page.get_by_text("60 frames").first.wait_for()
    assert "60 targets" in page.locator("#status").inner_text()
    assert page.locator("#errors").inner_text().count("pelvis") == 1
    page.screenshot(path=str(screenshots / "03_generated.png"), full_page=True)

    hrefs = [a.get_attribute("href") for a in page.locator("#downloads a[href]").all()]
    links = {href.rsplit("/", 1)[-1]: href for href in hrefs}
    expected = {"motion.bvh", "motion.glb", "motion.npz", "joints.npy", "report.json", "control.json"}
    assert expected <= set(links), links
    assert _preview_drawn_pixels(page) > 200  # the glb's rig drawn in the 3D view (its background is flat)
    bvh = page.request.get(links["motion.bvh"])
    assert bvh.ok and bvh.text().startswith("HIERARCHY")
    control = json.loads(page.request.get(links["control.json"]).text())
    assert control["length"] == 60 and len(control["targets"]) == 60  # the path spread over every frame
    positions = {t["frame"]: t["position"] for t in control["targets"] if t["joint"] == "pelvis"}
    for frame, (x, z) in ((0, POINTS_XZ[0]), (59, POINTS_XZ[-1])):
        assert abs(positions[frame][0] - x) <= TOLERANCE_M and abs(positions[frame][2] - z) <= TOLERANCE_M
        assert positions[frame][1] == pytest.approx(0.92)  # the pelvis' default height
    video = page.locator("#video video").get_attribute("src")
    assert video and page.request.get(video).ok


def test_bad_input_shows_a_one_line_error(page, screenshots):
    page.locator("#prompt textarea").fill("a person jumps")
    length = page.locator("#length input")
    length.fill("500")
    length.press("Tab")
    page.locator("#generate").click()
    message = page.get_by_text("length must be 40..196 frames")
    message.first.wait_for(state="visible", timeout=60_000)
    text = message.first.inner_text()
    assert "Traceback" not in text and "\n" not in text.strip()
    page.screenshot(path=str(screenshots / "04_error.png"), full_page=False)
    # The app still works after the error.
    length.fill("40")
    length.press("Tab")
    page.locator("#schedule label", has_text="none").click()
    page.locator("#generate").click()
    page.get_by_text("40 frames").first.wait_for(timeout=GENERATE_S * 1000)
    page.locator("#downloads a[href$='motion.bvh']").first.wait_for()
