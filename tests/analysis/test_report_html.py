"""The report as a web page (analysis/report_html.py) and the in-page replay (analysis/replay.py):
the payload against the recording it thins, the page's self-containment, the one-line errors,
and the page in a real headless Chromium (Debian's `chromium`, driven by Playwright): no console
error, no request leaving the page, the replay moving frame by frame, drawn canvases.

The browser tests skip where Chromium or Playwright is missing, except under CI (`CI` set), where
`.ci/run` installs Chromium and they must run.
"""

from __future__ import annotations

import base64
import io
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import cli as run_cli

from taichi_swarm.analysis.figures_behaviour import field_image
from taichi_swarm.analysis.loaders import load_behaviour, sim_config_of
from taichi_swarm.analysis.replay import FIELD_PIXELS, _field_images, replay_data, write_replay
from taichi_swarm.analysis.style import FIELD_CMAP
from taichi_swarm.config import SimConfig
from taichi_swarm.study import rundir
from taichi_swarm.study.behaviour import record_behaviour
from taichi_swarm.study.evolve import run_evolution
from taichi_swarm.study.experiment import ExperimentConfig, RetestConfig
from taichi_swarm.study.optimisers.de import DEConfig

ARCH = os.environ.get("TAICHI_SWARM_TEST_ARCH", "cpu")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
QUIET = lambda *a, **k: None  # noqa: E731


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    """Two arenas x 1 run x 2 generations; behaviour: 3 recordings of 30 s (300 periods)."""
    out = tmp_path_factory.mktemp("html") / "tiny"
    exp = ExperimentConfig(name="tiny", arenas=(10.0, 30.0), runs=1, repetitions=1, arch=ARCH,
                           de=DEConfig(population=4, generations=2),
                           sim={"duration": 10.0})  # fmt: skip
    run_evolution(exp, out, show_progress=False)
    record_behaviour(out, RetestConfig.load("behaviour", repetitions=3, duration=30.0), echo=QUIET)
    return out


def floats(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4")


def png_of(uri: str) -> np.ndarray:
    from PIL import Image

    assert uri.startswith("data:image/png;base64,")
    with Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1]))) as im:
        return np.asarray(im.convert("RGBA"))


def test_the_payload_is_the_recording_thinned(experiment):
    data = replay_data(experiment, every=7, repetitions=2)
    assert data["every"] == 7 and [a["arena"] for a in data["arenas"]] == [10.0, 30.0]
    for a in data["arenas"]:
        ds = load_behaviour(experiment, a["arena"])
        cfg = sim_config_of(ds)
        want = ds.positions.values[:2, ::7]
        assert (a["repetitions"], a["frames"], a["robots"]) == want.shape[:3] == (2, 43, 14)
        np.testing.assert_array_equal(floats(a["positions"]).reshape(want.shape), want)
        np.testing.assert_array_equal(floats(a["headings"]).reshape(want.shape[:3]),
                                      ds.headings.values[:2, ::7])  # fmt: skip
        np.testing.assert_allclose(a["order"], ds.order.values[:2, ::7], atol=5e-5)
        np.testing.assert_allclose(a["mean_field"], ds.mean_field.values[:2, ::7], atol=5e-5)
        assert a["dt"] == pytest.approx(0.7) and a["walls"] == cfg.walls
        assert a["run"] == ds.attrs["run"]
        # the view: the square holding the arena and every recorded position (no walls here)
        x0, y0, side = a["view"]
        pos = ds.positions.values[:2].reshape(-1, 2)
        assert not cfg.walls and (pos >= [x0, y0]).all() and (pos <= [x0 + side] * 2).all()
        assert x0 <= 0 and y0 <= 0 and x0 + side >= cfg.arena_size <= y0 + side
        # the field image is y up: its top row is the field along the view's top edge
        assert len(a["fields"]) == 1
        img = png_of(a["fields"][0]["src"])
        assert img.shape == (FIELD_PIXELS, FIELD_PIXELS, 4)
        g = field_image(cfg, (x0, x0 + side), (y0, y0 + side), FIELD_PIXELS)
        rgba = (FIELD_CMAP(np.clip(g / cfg.field_max, 0, 1)) * 255).astype(np.uint8)
        np.testing.assert_array_equal(img, rgba[::-1])


def test_field_images_are_y_up():
    """The picture's top row is the field along y = top of the view: on the corner circle,
    whose peak is at (0, 0), the image is darkest (highest G) at its bottom-left."""
    cfg = SimConfig(landscape="circle_corner", arena_size=10.0)
    (image,) = _field_images(cfg, (0.0, 0.0, 10.0), np.arange(3))
    img = png_of(image["src"])[..., 0].astype(int)  # grey: red = green = blue
    g = field_image(cfg, (0, 10), (0, 10), FIELD_PIXELS)  # row = y
    np.testing.assert_array_equal(img[::-1], (FIELD_CMAP(g / cfg.field_max)[..., 0] * 255)
                                  .astype(np.uint8))  # fmt: skip
    assert img[-1, 0] < img[0, 0] and img[-1, 0] < img[-1, -1]


def test_all_repetitions_and_one_arena(experiment):
    data = replay_data(experiment / "behaviour.h5", arenas=[30], every=10, repetitions=None)
    (a,) = data["arenas"]
    assert (a["arena"], a["repetitions"], a["frames"]) == (30.0, 3, 30)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"every": 0}, "--replay-every: expected a frame stride >= 1"),
        ({"every": 2.5}, "--replay-every: expected a frame stride >= 1"),
        ({"repetitions": 0}, "--replay-repetitions: expected a number of recordings >= 1"),
        ({"arenas": [45.0]}, "--arena: 45 m is not recorded in"),
    ],
)
def test_bad_replay_settings_are_one_line_errors(experiment, kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        replay_data(experiment, **kwargs)


def test_report_html_is_one_self_contained_page(experiment):
    proc = run_cli("report", str(experiment), "--html", "--formats", "pdf",
                   "--replay-repetitions", "2")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    page = (experiment / "report" / "report.html").read_text()
    # every figure inlined as a PNG, though only PDFs were asked for as files
    figures = sorted(p.stem for p in (experiment / "report").glob("*.pdf"))
    assert len(figures) == 5 and not list((experiment / "report").glob("*.png"))
    for name in figures:
        assert f'alt="{name}" src="data:image/png;base64,' in page, name
    # nothing is fetched: every src is a data URI, no stylesheet or script from elsewhere
    assert all(s.startswith("data:") for s in re.findall(r'src="([^"]*)"', page))
    assert "<link" not in page and "http://" not in page and "https://" not in page
    assert "[PDF](" not in page and ".pdf" not in page  # no links to files left behind
    assert page.count("<canvas") == 2 and "taichiSwarmReplay" in page
    # the provenance of the data: the run files' writer and behaviour.h5's
    assert "<h2>Provenance</h2>" in page and "behaviour.h5 (" in page
    exp = rundir.load_experiment(experiment)  # the experiment's JSON is folded in
    assert f'"name": "{exp.name}"' in page
    md = (experiment / "report" / "report.md").read_text()
    assert "## Provenance" in md and "| 2 run files (arena10/run0.h5, …) |" in md
    assert "report/report.html" in rundir.manifest(experiment)


def test_report_html_bad_flags_are_one_line_errors(experiment):
    for flag, value, message in (("--replay-every", "0", "--replay-every: expected"),
                                 ("--replay-repetitions", "-1", "--replay-repetitions: "
                                  "expected")):  # fmt: skip
        proc = run_cli("report", str(experiment), "--html", flag, value)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert message in proc.stderr and "Traceback" not in proc.stderr


def test_animate_writes_the_replay_as_a_page(experiment, tmp_path):
    out = tmp_path / "replay.html"
    proc = run_cli("animate", str(experiment / "behaviour.h5"), "--out", str(out), "--arena",
                   "30", "--every", "5")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    page = out.read_text()
    assert page.count("<canvas") == 1 and page.count('<option value="') == 5 + 3  # speeds, reps
    proc = run_cli("animate", str(experiment), "--out", str(tmp_path / "r.html"), "--every", "0")
    assert proc.returncode == 2 and "--every: expected a frame stride" in proc.stderr


# In a real browser -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if CHROMIUM is None or sync_playwright is None:
        missing = "Debian's chromium" if CHROMIUM is None else "playwright (the dev extra)"
        if os.environ.get("CI"):
            pytest.fail(f"the browser tests need {missing}; .ci/run installs it")
        pytest.skip(f"needs {missing}")
    with sync_playwright() as p:
        # as root in a closed network: no sandbox, no background connections (they fail)
        b = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"])  # fmt: skip
        yield b
        b.close()


def open_page(browser, path: Path):
    """The page at path, with every console error, page error and request it makes."""
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    seen = {"errors": [], "requests": []}
    page.on("console", lambda m: m.type == "error" and seen["errors"].append(m.text))
    page.on("pageerror", lambda e: seen["errors"].append(str(e)))
    page.on("request", lambda r: seen["requests"].append(r.url))
    page.goto(path.as_uri())
    page.wait_for_function("window.taichiSwarmReplay !== undefined")
    return page, seen


def canvas_pixels(page, index: int) -> np.ndarray:
    from PIL import Image

    shot = page.locator("#taichi-swarm-replay canvas").nth(index).screenshot()
    with Image.open(io.BytesIO(shot)) as im:
        return np.asarray(im.convert("RGB")).astype(int)


def test_the_report_page_replays_in_chromium(experiment, browser):
    report = experiment / "report" / "report.html"
    if not report.exists():
        assert run_cli("report", str(experiment), "--html").returncode == 0
    page, seen = open_page(browser, report)
    replay = "window.taichiSwarmReplay"
    assert page.evaluate(f"{replay}.frames") == 30 and page.evaluate(f"{replay}.frame()") == 0
    # drawn: the grey field, the arena's wall and the robots in the arena's colour
    first = [canvas_pixels(page, k) for k in (0, 1)]
    for img in first:
        colours = {tuple(c) for c in img.reshape(-1, 3)[::7]}
        assert len(colours) > 50 and (img.std(axis=(0, 1)) > 10).all()
    # frame by frame: each step moves the clock by one frame and redraws the swarm
    for k in range(1, 6):
        page.locator("#tsr-slider").evaluate(
            f"(s) => {{ s.value = {k}; s.dispatchEvent(new Event('input')); }}")  # fmt: skip
        assert page.evaluate(f"{replay}.frame()") == k
        assert page.locator("#tsr-time").inner_text() == f"t = {k:.1f} s"
    moved = [canvas_pixels(page, k) for k in (0, 1)]
    assert all(np.abs(a - b).sum() > 0 for a, b in zip(first, moved, strict=True))
    # play runs the clock forward until paused; then it stays
    page.locator("#tsr-speed").select_option("30")
    page.locator("#tsr-play").click()
    page.wait_for_function(f"{replay}.frame() >= 12", timeout=10_000)
    page.locator("#tsr-play").click()
    assert not page.evaluate(f"{replay}.playing()")
    held = page.evaluate(f"{replay}.frame()")
    page.wait_for_timeout(300)
    assert page.evaluate(f"{replay}.frame()") == held and 12 <= held < 30
    # another repetition is another swarm
    page.locator("#tsr-repetition").select_option("0")
    shot = page.screenshot(full_page=True)
    assert len(shot) > 50_000
    assert seen["errors"] == []
    assert {u for u in seen["requests"] if not u.startswith("data:")} == {report.as_uri()}
    page.close()


def test_a_standalone_replay_of_every_recording_in_chromium(experiment, browser, tmp_path):
    out = write_replay(experiment / "behaviour.h5", tmp_path / "r.html", every=10,
                       repetitions=None)  # fmt: skip
    page, seen = open_page(browser, out)
    before = canvas_pixels(page, 1)
    page.locator("#tsr-repetition").select_option("2")
    after = canvas_pixels(page, 1)
    assert np.abs(before - after).sum() > 0  # the third recording's swarm is elsewhere
    page.evaluate("window.taichiSwarmReplay.seek(1e9)")
    assert page.evaluate("window.taichiSwarmReplay.frame()") == 29
    assert seen["errors"] == []
    page.close()
