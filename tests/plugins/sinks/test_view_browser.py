"""The live view in a real headless Chromium: ``serve --view`` and ``view`` against real hubs on loopback.

The page must name the demo actor with fps > 0, and the skeleton must be drawn
and move: two screenshots some frames apart differ inside the region the page
reports around the drawn joints, and that region is not background only.
``AXISBRIDGE_VIEW_SCREENSHOT=docs/img/view.png`` keeps the second screenshot
of the ``serve --view`` test (the README's picture).
"""

from __future__ import annotations

import asyncio
import io
import os
import signal
import sys
from collections.abc import AsyncIterator

import pytest
from _browser import Page, browser_page
from _paths import ROOT
from _sockets import free_port
from PIL import Image, ImageChops

BACKGROUND = (20, 23, 28)  # the scene's clear colour, #14171c
READY = (
    "(() => { const r = document.querySelector('#actors tr[data-actor]');"
    " return r && Number(r.dataset.fps) > 0 && document.body.dataset.bodyBox ? [r.dataset.actor, Number(r.dataset.fps)] : null; })()"
)


async def _spawn(*args: str) -> asyncio.subprocess.Process:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("AXISBRIDGE_DEBUG", None)
    return await asyncio.create_subprocess_exec(
        sys.executable, "-m", "axisbridge", *args, cwd=ROOT, env=env, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE
    )


async def _line_with(proc: asyncio.subprocess.Process, text: str, timeout: float = 20.0) -> str:
    """The first stderr line of ``proc`` containing ``text``."""
    assert proc.stderr is not None
    seen = []
    async with asyncio.timeout(timeout):
        while True:
            line = (await proc.stderr.readline()).decode()
            if not line:
                raise AssertionError(f"process ended (code {await proc.wait()}) before saying {text!r}: {''.join(seen)}")
            seen.append(line)
            if text in line:
                return line


async def _stop(proc: asyncio.subprocess.Process) -> tuple[int, str]:
    if proc.returncode is None:
        proc.send_signal(signal.SIGINT)
    assert proc.stderr is not None
    rest = await asyncio.wait_for(proc.stderr.read(), 20)
    return await asyncio.wait_for(proc.wait(), 20), rest.decode()


@pytest.fixture
async def procs() -> AsyncIterator[list[asyncio.subprocess.Process]]:
    started: list[asyncio.subprocess.Process] = []
    yield started
    for proc in started:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


def _box(text: str, size: tuple[int, int], pad: int = 6) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = (float(v) for v in text.split(","))
    return (max(0, int(x0) - pad), max(0, int(y0) - pad), min(size[0], int(x1) + pad + 1), min(size[1], int(y1) + pad + 1))


def _union(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def _count(image: Image.Image, threshold: int = 40) -> int:
    """Pixels of ``image`` (a difference image) whose luminance is above ``threshold``."""
    return int(image.convert("L").point(lambda v: 255 if v > threshold else 0).histogram()[255])


async def _check_drawn_and_moving(page: Page, url: str, keep: str | None = None) -> tuple[str, float]:
    """Load ``url``; wait for the actor and fps; two screenshots 10+ frames messages apart must differ where the body is."""
    await page.call("Page.navigate", url=url)
    actor, fps = await page.wait_for(READY, "the page to name an actor with fps > 0 and draw it")
    shot_a = Image.open(io.BytesIO(await page.screenshot()))
    box_a = await page.evaluate("document.body.dataset.bodyBox")
    frames = int(await page.evaluate("document.body.dataset.frames"))
    await page.wait_for(f"Number(document.body.dataset.frames) >= {frames + 10}", "10 more frames messages")
    png_b = await page.screenshot()
    shot_b = Image.open(io.BytesIO(png_b))
    box_b = await page.evaluate("document.body.dataset.bodyBox")
    region = _union(_box(box_a, shot_a.size), _box(box_b, shot_b.size))
    assert region[2] - region[0] > 10 and region[3] - region[1] > 30, f"the drawn body's region is too small: {region}"
    crop_a, crop_b = shot_a.convert("RGB").crop(region), shot_b.convert("RGB").crop(region)
    background = Image.new("RGB", crop_b.size, BACKGROUND)
    drawn = _count(ImageChops.difference(crop_b, background))
    assert drawn > 50, f"only {drawn} pixels differ from the background where the body is ({region})"
    moved = _count(ImageChops.difference(crop_a, crop_b))
    assert moved > 20, f"only {moved} pixels changed where the body is drawn ({region}) in 10 frames messages"
    if keep:
        with open(keep, "wb") as out:
            out.write(png_b)
    return str(actor), float(fps)


async def test_serve_view_draws_the_demo_walking(procs: list[asyncio.subprocess.Process]) -> None:
    view_port, zmq_port = free_port(), free_port()
    proc = await _spawn("serve", "--view", "--view-port", str(view_port), "--sink", f"zmq+tcp://127.0.0.1:{zmq_port}", "--no-status")
    procs.append(proc)
    url = f"http://127.0.0.1:{view_port}/"
    await _line_with(proc, url)  # the start-up line names the page's address
    async with browser_page() as page:
        actor, fps = await _check_drawn_and_moving(page, url, keep=os.environ.get("AXISBRIDGE_VIEW_SCREENSHOT"))
        assert actor == "demo_walk" and fps > 0
        sinks = await page.evaluate("[...document.querySelectorAll('#sinks tr[data-sink]')].map(r => r.dataset.sink)")
        assert f"zmq+tcp://127.0.0.1:{zmq_port}" in sinks and f"view:{url}" in sinks
        source = await page.evaluate("document.querySelector('#sources tr[data-source]').textContent")
        assert "streaming" in source
        # the height plot stands on the floor: a foot within a step of it, the head at a person's height
        for bone, low, high in (("RightFoot", -0.01, 0.5), ("Head", 1.2, 2.0)):
            await page.evaluate(
                f"(() => {{ const b = document.getElementById('plot-bone'), q = document.getElementById('plot-quantity');"
                f" b.value = {bone!r}; q.value = '3'; q.dispatchEvent(new Event('change')); }})()"
            )
            ready = f"(() => {{ const p = document.getElementById('plot'); return p.dataset.quantity === '3' && p.dataset.bone === {bone!r} ? [Number(p.dataset.min), Number(p.dataset.now)] : null; }})()"
            least, now = await page.wait_for(ready, f"the height plot of {bone}")
            assert low <= least <= now <= high, (bone, least, now)
    code, err = await _stop(proc)
    assert code == 0, err


async def test_view_command_shows_a_running_hub(procs: list[asyncio.subprocess.Process]) -> None:
    view_port, zmq_port = free_port(), free_port()
    hub = await _spawn("serve", "--sink", f"zmq+tcp://127.0.0.1:{zmq_port}", "--no-status")
    procs.append(hub)
    await _line_with(hub, "Ctrl-C stops")
    view = await _spawn("view", f"tcp://127.0.0.1:{zmq_port}", "--port", str(view_port))
    procs.append(view)
    url = f"http://127.0.0.1:{view_port}/"
    line = await _line_with(view, url)
    assert f"tcp://127.0.0.1:{zmq_port}" in line
    async with browser_page() as page:
        actor, fps = await _check_drawn_and_moving(page, url)
        assert actor == "demo_walk" and fps > 0
        # the status shown is the running hub's own: its ZeroMQ sink, with this viewer as a subscriber
        sinks = await page.evaluate("[...document.querySelectorAll('#sinks tr[data-sink]')].map(r => r.dataset.sink)")
        assert sinks == [f"zmq+tcp://127.0.0.1:{zmq_port}"]
    code, err = await _stop(view)
    assert code == 0, err
    assert "received" in err
    code, err = await _stop(hub)
    assert code == 0, err


async def test_serve_view_shows_a_sensor_source_s_calibration(procs: list[asyncio.subprocess.Process]) -> None:
    """A sensors+udp source fed by the simulator: the page words its calibration as the live line does."""
    view_port, udp = free_port(), free_port()
    source = f"sensors+udp://127.0.0.1:{udp}?calibrate_seconds=1.5"
    proc = await _spawn("serve", "--source", source, "--view", "--view-port", str(view_port), "--no-status")
    procs.append(proc)
    url = f"http://127.0.0.1:{view_port}/"
    await _line_with(proc, url)
    calibration = "(() => { const r = document.querySelector('#sources tr[data-calibration]'); return r ? r.textContent : null; })()"
    async with browser_page() as page:
        await page.call("Page.navigate", url=url)
        assert await page.wait_for(calibration, "the sensor source's calibration row") == "waiting for modules"
        sim = await _spawn("simulate", "sensors", "--udp", f"127.0.0.1:{udp}", "--tpose-seconds", "3")
        procs.append(sim)
        pose2 = f"(() => {{ const t = {calibration}; return t && t.startsWith('calibrating (pose 2 of 5: A-pose') ? t : null; }})()"
        text = await page.wait_for(pose2, "the page to ask for the A-pose", timeout=30.0)
        assert "hold" in text and " s)" in text
    await _stop(sim)
    code, err = await _stop(proc)
    assert code == 0, err
