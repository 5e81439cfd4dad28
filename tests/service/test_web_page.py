"""The operator's page in a real browser: Debian's Chromium driven headless by
Playwright, against a real uvicorn process serving the simulated cell on loopback.

Loads the page, enters the token, plans (a dry run), runs a simulated
calibration to the end, checks the result, a plot and an export, compares two
results, then cancels a second run midway. A screenshot of the finished page
is written under the test's temporary directory.

Issue 16's page defects each have a check here: the token note, the token kept
for the tab's session and stale 401 messages cleared; the plan panel in operator
terms with the internals behind "details"; the result card with both transform
directions, units and 1-sigma (screenshotted: ``result_card.png``); an export
error next to the export buttons; history with method, views, devices and
delete; "open" on a dry-run row; a comparison of rotation and translation with
its significance; the API docs with every request kept on the machine.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest
from playwright import sync_api as playwright_sync

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
TOKEN = "page-test-token"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    yield from _serve(tmp_path_factory.mktemp("service-data"))


FIXED_CELL_CONFIG = """
[robots.sim]
url = "sim"
model = "ur5e"

[cameras.stand]
url = "sim?mount=fixed"
"""


@pytest.fixture(scope="module")
def fixed_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The service with the simulated eye-to-hand cell: a camera on a stand."""
    data = tmp_path_factory.mktemp("fixed-data")
    (data / "motioncal.toml").write_text(FIXED_CELL_CONFIG)
    yield from _serve(data, data / "motioncal.toml")


def _serve(data: Path, config: Path | None = None) -> Iterator[str]:
    host = "127.0.0.1"
    port = _free_port(host)
    # the probe opens the simulated camera, which builds its scene and texture (2.0 s at
    # load 22 here): on a loaded machine that can pass the 3 s default, and the page then
    # shows it as not answering
    env = {**os.environ, "MOTIONCAL_TOKEN": TOKEN, "MOTIONCAL_DEVICE_PROBE_TIMEOUT_S": "30"}
    env.pop("MOTIONCAL_CONFIG", None)
    if config is not None:
        env["MOTIONCAL_CONFIG"] = str(config)
    log = open(data / "server.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--host",
            host,
            "--port",
            str(port),
            "--data-dir",
            str(data),
            "--log-level",
            "warning",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://{host}:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{url}/healthz", timeout=2) as resp:
                if resp.status == 200:
                    break
        except OSError:
            time.sleep(0.2)
    else:
        proc.kill()
        raise AssertionError(f"the service did not start: {(data / 'server.log').read_text()}")
    try:
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    assert Path(CHROMIUM).exists(), "Debian's chromium is needed (.ci/run installs it)"
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def canvas_has_drawing(page, selector: str) -> bool:
    """Whether the canvas holds more than one colour (something was drawn)."""
    return page.eval_on_selector(
        selector,
        """c => { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                  const first = d.slice(0, 4).join(); let other = 0;
                  for (let i = 0; i < d.length; i += 4 * 7)
                      if (d.slice(i, i + 4).join() !== first) other++;
                  return other > 20; }""",
    )


def test_plan_run_judge_export_compare_and_cancel(server: str, browser, tmp_path: Path) -> None:
    context = browser.new_context(accept_downloads=True, viewport={"width": 1400, "height": 1800})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.on("dialog", lambda dialog: dialog.accept())  # "delete job ...?"
    page.goto(server + "/")
    assert page.title().startswith("motioncal")
    # where the token comes from, said on the page
    note = page.inner_text("#token-note")
    assert "MOTIONCAL_TOKEN" in note and "motioncal serve" in note

    # without a token the reads are refused, and the page says so next to the token
    page.wait_for_selector("#token-error:has-text('valid token')")
    # the token, once; reads need it too (open_reads is off by default)
    page.fill("#token", TOKEN)
    page.click("#token-use")
    page.wait_for_selector("#device-rows td:has-text('sim')")
    page.wait_for_selector("#device-rows .badge.warn")  # listed, not probed (finding 5)
    page.click("#devices-refresh")  # the probe: only on request
    page.wait_for_function("document.querySelectorAll('#device-rows .badge.ok').length >= 2")
    assert page.locator("#device-rows .badge.ok").count() == 2  # robot and camera answer
    # the stale 401 messages are gone once the token works
    page.wait_for_function("() => !document.querySelector('[data-auth]')")
    assert page.inner_text("#token-error") == "" and "401" not in page.inner_text("body")
    # kept for the tab's session: a reload needs no new token
    page.reload()
    page.wait_for_selector("#device-rows td:has-text('sim')")
    assert "session" in page.inner_text("#token-state")

    # plan: a dry run validates the plan; poses, axes, uniqueness check, prediction
    page.fill("#views", "6")
    page.fill("#scene-distance", "0.5")
    page.click("#plan-button")
    page.wait_for_selector("#plan-out:not([hidden])", timeout=60_000)
    assert page.inner_text("#plan-verdict") == "ok"
    assert "dry run: dry_run" in page.inner_text("#plan-reasons")
    # the plan in operator terms; the solver's internals only behind "details"
    page.wait_for_selector("#plan-summary tr:has-text('motion time')")
    summary = page.inner_text("#plan-summary")
    for term in ("predicted hand-eye rotation error", "motion time", "closest to the arm's reach",
                 "closest to a joint limit"):  # fmt: skip
        assert term in summary, term
    assert "eq9" not in summary and "flip_fraction" not in summary
    assert not page.is_visible("#plan-predicted")
    page.click("#plan-details summary")
    assert page.is_visible("#plan-predicted")
    assert "rotation_error_deg" in page.inner_text("#plan-predicted")
    assert canvas_has_drawing(page, "#plot-top") and canvas_has_drawing(page, "#plot-side")

    # run to the end, following the SSE stream
    page.click("#start-button")
    page.wait_for_selector("#result-out:not([hidden])", timeout=180_000)
    log = page.inner_text("#event-log")
    for event in ("pose_reached", "frame_grabbed", "tracked", "solved", "end: succeeded"):
        assert event in log
    assert page.inner_text("#result-verdict") == "ok"
    assert float(page.get_attribute("#run-progress", "value")) == 6
    assert canvas_has_drawing(page, "#thumbnail")
    # the result card: both transform directions, labelled, every value with its unit and 1-sigma
    page.wait_for_selector("#result-params table[data-key=tcp_camera]")
    params = page.inner_text("#result-params")
    assert "camera <- TCP (T_camera_tcp" in params
    assert "pose in the TCP frame (T_tcp_camera" in params
    for key, unit in (("camera", "px"), ("camera_tcp", "mm"), ("camera_tcp", "deg"),
                      ("tcp_camera", "mm"), ("tcp_camera", "deg")):  # fmt: skip
        rows = page.locator(f"#result-params table[data-key={key}] tbody tr:has-text(' {unit}')")
        assert rows.count() >= 3, (key, unit)
        assert "±" in rows.first.inner_text(), (key, unit)
    assert "fixed" in page.inner_text("#result-params table[data-key=camera]")  # skew, distortion
    # the result's own warnings, each next to the verdict, and an ok with caveats says so
    # (the routine now tracks most of the image: the demo's result may carry none)
    job_id = page.inner_text("#run-job").split()[1].rstrip(":")
    warnings = _api(server, "GET", f"/v1/calibrations/{job_id}/presentation")["result"]["warnings"]
    shown = page.inner_text("#result-warnings")
    assert all(w["code"] in shown for w in warnings), (warnings, shown)
    assert page.is_visible("#result-caveats") == bool(warnings)
    if warnings:
        assert f"{len(warnings)} warning" in page.inner_text("#result-caveats")
    page.locator("#result").screenshot(path=str(tmp_path / "result_card.png"))
    assert (tmp_path / "result_card.png").stat().st_size > 10_000
    page.wait_for_function(
        "() => [...document.querySelectorAll('#report-plots img')].some(i => i.naturalWidth > 0)",
        timeout=60_000,
    )

    # export: every format has a button; the OpenCV file is what cv::FileStorage reads
    formats = page.eval_on_selector_all("#exports button", "bs => bs.map(b => b.dataset.format)")
    assert set(formats) >= {"json", "opencv", "camera_info", "urdf", "xacro", "depthai"}
    with page.expect_download() as download:
        page.click("#exports button[data-format=opencv]")
    saved = tmp_path / download.value.suggested_filename
    download.value.save_as(saved)
    fs = cv2.FileStorage(str(saved), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    fs.release()
    assert K.shape == (3, 3) and K[0, 0] > 100
    # an export error lands next to the export buttons, in the result card
    page.route(
        "**/export?format=urdf*",
        lambda route: route.fulfill(status=409, body='{"detail": "urdf: test refusal"}'),
    )
    page.click("#exports button[data-format=urdf]")
    page.wait_for_selector("#result #export-error:has-text('test refusal')")
    assert page.inner_text("#run-error") == ""

    # a second run, cancelled midway: the robot stops, the job says so
    page.click("#start-button")
    page.wait_for_function(
        "() => document.querySelector('#event-log').innerText.includes('frame_grabbed')",
        timeout=60_000,
    )
    page.click("#cancel-button")
    page.wait_for_function(
        "() => document.querySelector('#run-job').innerText.includes('cancelled')", timeout=60_000
    )
    assert "cancel requested" in page.inner_text("#event-log")

    # history: both runs are listed with method, views and devices; two results side by side
    page.click("#history-refresh")
    page.wait_for_selector("#history-rows tr:has-text('succeeded')")
    assert page.locator("#history-rows tr:has-text('cancelled')").count() >= 1
    done = page.inner_text("#history-rows tr:has-text('succeeded')")
    assert "auto" in done and "\t6\t" in done and "sim + sim" in done
    # "open" on a dry-run row shows its plan and says there is no result: no TypeError
    page.click("#history-rows tr:has-text('dry run') button.open")
    page.wait_for_selector("#history-error:has-text('a dry run')")
    page.click("#start-button")
    page.wait_for_function(
        "() => document.querySelectorAll('#history-rows tr').length >= 4"
        " && document.querySelector('#run-job').innerText.includes('succeeded')",
        timeout=180_000,
    )
    rows = page.locator("#history-rows tr:has-text('succeeded') input.pick")
    rows.nth(0).check()
    rows.nth(1).check()
    page.click("#compare-button")
    page.wait_for_selector("#compare-rotation")
    drift = float(page.inner_text("#compare-rotation").split()[0])
    assert 0 <= drift < 5  # the same simulated mount twice
    shift = float(page.inner_text("#compare-translation").split()[0])
    assert 0 <= shift < 100
    for which in ("rotation", "translation"):
        assert page.inner_text(f"#compare-{which}-significance").endswith("σ)") or "σ" in (
            page.inner_text(f"#compare-{which}-significance")
        )
    assert "σ" in page.inner_text("#compare-out table")
    # delete: the cancelled run leaves the history
    cancelled = page.locator("#history-rows tr:has-text('cancelled')").count()
    page.click("#history-rows tr:has-text('cancelled') button.delete")
    page.wait_for_function(
        f"() => [...document.querySelectorAll('#history-rows tr')]"
        f".filter(r => r.innerText.includes('cancelled')).length === {cancelled - 1}"
    )

    page.screenshot(path=str(tmp_path / "operator_page.png"), full_page=True)
    assert (tmp_path / "operator_page.png").stat().st_size > 10_000
    assert errors == []
    context.close()


def test_the_api_docs_need_no_internet(server: str, browser) -> None:
    """Before: /docs was blank without internet (Swagger UI came from a CDN)."""
    context = browser.new_context()
    outside: list[str] = []

    def only_the_service(route) -> None:
        if route.request.url.startswith(server):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    context.route("**/*", only_the_service)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(server + "/docs")
    page.wait_for_selector(".op[data-path='/v1/solve']", timeout=30_000)
    assert "/v1/calibrations" in page.inner_text("body")
    assert outside == [] and errors == []
    context.close()


def _api(server: str, method: str, path: str, body: object = None) -> dict:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(server + path, data=data, method=method)
    req.add_header("Authorization", f"Bearer {TOKEN}")
    req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.loads(resp.read())


def test_the_oak_card_exports_over_a_factory_file_and_confirms_a_write(
    server: str, browser, tmp_path: Path
) -> None:
    """service/web/oak.js: the depthai export over the factory calibration the operator
    picks, and "write to OAK" behind a confirmation, its refusal shown next to it."""
    import depthai as dai
    import numpy as np

    from sim_backend.stereo_rig import FACTORY_IDENTITY, make_rig, oak_factory_calibration

    job = _api(server, "POST", "/v1/calibrations", {"plan": {"n_views": 6}})["id"]
    deadline = time.monotonic() + 240
    while _api(server, "GET", f"/v1/calibrations/{job}")["state"] in ("queued", "running"):
        assert time.monotonic() < deadline, "the simulated run did not finish"
        time.sleep(1)
    rng = np.random.default_rng(0)
    factory = oak_factory_calibration(make_rig(rng), rng)
    factory_file = tmp_path / "factory.json"
    factory_file.write_text(json.dumps(factory.eepromToJson()))

    context = browser.new_context(accept_downloads=True)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    dialogs: list[str] = []

    def on_dialog(dialog) -> None:
        dialogs.append(dialog.message)
        dialog.dismiss() if len(dialogs) == 1 else dialog.accept()

    page.on("dialog", on_dialog)
    page.goto(server + "/")
    page.fill("#token", TOKEN)
    page.click("#token-use")
    page.wait_for_selector(f"#history-rows button.open[data-id='{job}']")
    page.click(f"#history-rows button.open[data-id='{job}']")
    page.wait_for_selector("#oak-card:not([hidden])")
    # no file picked: said next to the export
    page.click("#oak-export")
    page.wait_for_selector("#oak-export-error:has-text('pick the OAK')")
    page.set_input_files("#oak-factory-file", str(factory_file))
    with page.expect_download() as download:
        page.click("#oak-export")
    saved = tmp_path / "exported.json"
    download.value.save_as(saved)
    exported = dai.CalibrationHandler(str(saved))
    assert exported.getEepromData().productName == FACTORY_IDENTITY["productName"]
    assert page.inner_text("#oak-export-error") == ""
    assert "3 σ" in page.inner_text("#oak-export-out")
    # write to OAK: dismissed, nothing sent; confirmed, the service refuses (a sim camera)
    page.click("#oak-flash")
    page.wait_for_function("() => true")
    assert dialogs and "Write this calibration to the OAK" in dialogs[0]
    assert page.inner_text("#oak-flash-error") == ""
    page.click("#oak-flash")
    page.wait_for_selector("#oak-flash-error:has-text('not an OAK')")
    assert len(dialogs) == 2 and page.inner_text("#export-error") == ""
    assert errors == []
    context.close()


def test_a_fixed_camera_s_result_says_where_the_camera_is(fixed_server: str, browser) -> None:
    """Eye-to-hand (docs/eye_to_hand.md): a run on the camera fixed in the cell shows the
    camera's pose in the base frame, with units and 1-sigma, and offers easy_handeye."""
    page = browser.new_page(viewport={"width": 1400, "height": 1800})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(fixed_server + "/")
    page.fill("#token", TOKEN)
    page.click("#token-use")
    page.wait_for_selector("#camera option[value=stand]", state="attached")
    page.select_option("#camera", "stand")
    page.fill("#views", "5")
    page.click("#start-button")
    page.wait_for_selector("#result-out:not([hidden])", timeout=180_000)
    assert page.inner_text("#result-verdict") == "ok"
    page.wait_for_selector("#mount-out:not([hidden])")
    mount = page.inner_text("#mount-out")
    assert "fixed in the cell" in mount and "base_link -> camera" in mount and " mm" in mount
    page.wait_for_selector("#result-params table[data-key=base_camera]")
    params = page.inner_text("#result-params")
    assert "camera in base frame (T_base_camera" in params
    assert "T_camera_tcp" not in params
    rows = page.locator("#result-params table[data-key=base_camera] tbody tr:has-text(' mm')")
    assert rows.count() == 3 and "±" in rows.first.inner_text()
    assert page.locator("#exports button[data-format=easy_handeye]").count() == 1
    assert errors == []
    page.close()


def test_the_views_card_reviews_a_job_and_resolves_without_a_view(
    server: str, browser, tmp_path: Path
) -> None:
    """Issue 17, item 4: each view with its RMS, a thumbnail of its frame with the tracked
    points, exclusion by checkbox and a re-solve kept beside the job's own result."""
    auth = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    body = b'{"plan": {"n_views": 5}}'  # 4 left once view 2 is left out
    request = urllib.request.Request(f"{server}/v1/calibrations", body, auth, method="POST")
    with urllib.request.urlopen(request, timeout=30) as resp:
        job_id = json.loads(resp.read())["id"]
    events = urllib.request.Request(f"{server}/v1/calibrations/{job_id}/events", headers=auth)
    with urllib.request.urlopen(events, timeout=300) as resp:
        assert b"event: solved" in resp.read()  # the stream ends with the job

    context = browser.new_context(viewport={"width": 1400, "height": 1800})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(server + "/")
    page.fill("#token", TOKEN)
    page.click("#token-use")
    page.click("#history-refresh")
    page.click(f"#history-rows tr[data-id='{job_id}'] button.open")
    page.wait_for_selector("#review-out:not([hidden])")
    assert page.locator("#review-rows tr").count() == 5
    assert page.locator("#review-rows tr td:nth-child(2)").all_inner_texts() == [
        "1",
        "2",
        "3",
        "4",
        "5",
    ]
    rms = [float(t) for t in page.locator("#review-rows td.rms").all_inner_texts()]
    assert all(0 < r < 1 for r in rms)
    assert " mm, " in page.inner_text("#review-rows tr:first-child") and "deg" in page.inner_text(
        "#review-rows tr:first-child"
    )
    page.wait_for_function(
        "[...document.querySelectorAll('#review-rows img.view-thumb')]"
        ".every(i => i.complete && i.naturalWidth === 160)"
    )
    page.check("#review-rows tr[data-view='2'] input.exclude-view")
    page.click("#review-resolve")
    page.wait_for_selector("#review-resolved li:has-text('views left out 2')", timeout=120_000)
    assert page.inner_text("#review-resolved li .badge") == "ok"
    # redo view 3: the robot moves there again, the card comes back with every view tracked
    page.on("dialog", lambda dialog: dialog.accept())  # "move the robot ...?"
    old_thumb = page.get_attribute("#review-rows tr[data-view='3'] img", "src")
    page.click("#review-rows tr[data-view='3'] button.redo-view")
    page.wait_for_function(
        f"() => {{ const i = document.querySelector(\"#review-rows tr[data-view='3'] img\");"
        f" return i && i.src && i.src !== {json.dumps(old_thumb)} && i.complete"
        f" && i.naturalWidth === 160; }}",
        timeout=120_000,
    )
    assert page.locator("#review-rows tr").count() == 5
    page.locator("section#review").screenshot(path=str(tmp_path / "views_card.png"))
    assert (tmp_path / "views_card.png").stat().st_size > 10_000
    assert errors == [] and page.inner_text("#review-error") == ""
    context.close()


def test_plan_for_an_accuracy_on_the_plan_panel(server: str, browser) -> None:
    """Issue 13: the plan panel's accuracy field asks for the fewest views that reach it;
    the panel shows the predicted 1-sigma against the goal, and a bad field is named."""
    page = browser.new_page(viewport={"width": 1400, "height": 1400})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(server + "/")
    page.fill("#token", TOKEN)
    page.click("#token-use")
    page.wait_for_selector("#device-rows td:has-text('sim')")
    page.fill("#plan-accuracy", "0.1deg")
    page.click("#plan-button")
    page.wait_for_selector("#plan-accuracy-out:not([hidden])", timeout=120_000)
    rows = page.inner_text("#plan-accuracy-rows")
    for name in ("hand-eye rotation", "camera centre (TCP frame)", "fx"):
        assert name in rows, name
    assert "goal 0.1 deg: reached" in rows
    note = page.inner_text("#plan-accuracy-note")
    assert "the fewest views that reach the goal" in note
    assert page.inner_text("#plan-verdict") == "ok"
    # without an accuracy the panel still shows the prediction, for the views asked
    page.fill("#plan-accuracy", "")
    page.fill("#views", "5")
    page.click("#plan-button")
    page.wait_for_selector("#plan-accuracy-note:has-text('for the 5 views asked')", timeout=120_000)
    # a malformed accuracy is refused by the service, which names the field
    page.fill("#plan-accuracy", "0.1")
    page.click("#plan-button")
    page.wait_for_selector("#plan-error:has-text('accuracy')", timeout=60_000)
    assert errors == []
    page.close()


_CALIBRATED: dict[str, str] = {}


def _calibrated_job(server: str) -> str:
    """A finished simulated calibration (through the API), shared by the check tests."""
    if "id" in _CALIBRATED:
        return _CALIBRATED["id"]
    import json

    auth = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    body = json.dumps({"robot": "sim", "camera": "sim", "plan": {"n_views": 8}}).encode()
    request = urllib.request.Request(f"{server}/v1/calibrations", body, auth, method="POST")
    with urllib.request.urlopen(request, timeout=30) as resp:
        job_id = json.loads(resp.read())["id"]
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        get = urllib.request.Request(f"{server}/v1/calibrations/{job_id}", headers=auth)
        with urllib.request.urlopen(get, timeout=30) as resp:
            job = json.loads(resp.read())
        if job["state"] not in ("queued", "running"):
            break
        time.sleep(0.5)
    assert job["state"] == "succeeded" and job["result"]["verdict"] == "ok", job.get("error")
    _CALIBRATED["id"] = job_id
    return job_id


def _new_page(browser, url: str):
    """A fresh context's page at ``url``, and the list its script errors go to."""
    context = browser.new_context()
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    return context, page, errors


def test_verify_and_drift_check_buttons(server: str, browser, tmp_path: Path) -> None:
    """Issue 17: the shown calibration verified at new poses and drift-checked, from the page."""
    job_id = _calibrated_job(server)
    context, page, errors = _new_page(browser, server + "/")
    page.fill("#token", TOKEN)
    page.click("#token-use")
    page.click(f"#history-rows tr[data-id='{job_id}'] button.open", timeout=30_000)
    page.wait_for_selector("#verify-button:not([disabled])", timeout=30_000)
    assert job_id[:8] in page.inner_text("#check-job")
    page.click("#verify-button")
    page.wait_for_selector("#check-cancel:not([hidden])", timeout=30_000)  # a check job runs
    page.wait_for_selector("#verify-verdict", timeout=240_000)
    assert page.inner_text("#verify-verdict") == "pass"
    assert page.locator("#check-cancel").is_hidden()
    table = page.inner_text("#verify-errors")
    assert " px" in table and " mm" in table and " deg" in table
    page.fill("#drift-views", "3")
    page.click("#drift-button")
    page.wait_for_selector("#drift-verdict", timeout=240_000)
    assert page.inner_text("#drift-verdict") == "no_drift"
    # the intrinsics the calibration estimated (fx fy cx cy and the distortion it
    # fitted) and the 6 of the hand-eye
    estimated = _api(server, "GET", f"/v1/calibrations/{job_id}")["result"]["intrinsics"][
        "estimated"
    ]
    assert len(estimated) >= 4
    assert page.locator("#drift-params tbody tr").count() == len(estimated) + 6
    assert page.inner_text("#check-error") == ""
    page.locator("#check").screenshot(path=str(tmp_path / "check_card.png"))
    assert errors == []
    context.close()


def test_fleet_page_plots_each_parameter_with_its_sigma_band(
    server: str, browser, tmp_path: Path
) -> None:
    """Issue 17: the cell's history as one SVG plot per parameter, its 1-sigma band shaded."""
    _calibrated_job(server)
    context, page, errors = _new_page(browser, server + "/fleet")
    page.fill("#fleet-token", TOKEN)
    page.click("#fleet-token-use")
    page.wait_for_selector("#param-plots svg.param-plot", timeout=30_000)
    plots = page.locator("#param-plots svg.param-plot")
    assert plots.count() >= 4
    bands = page.eval_on_selector_all(
        "#param-plots svg.param-plot polygon.sigma-band",
        "ps => ps.map(p => p.getAttribute('points').trim().split(/\\s+/).length)",
    )
    assert len(bands) >= 4 and all(n >= 4 for n in bands)
    assert page.locator("#param-plots circle.value-dot").count() >= plots.count()
    assert "1-sigma" in page.inner_text("#plots-hint")
    page.locator("#plots").screenshot(path=str(tmp_path / "parameter_plots.png"))
    assert errors == []
    context.close()
