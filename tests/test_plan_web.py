"""The planner's web page: the API through a test client, and the page in a real headless
Chromium (Debian's ``chromium`` + ``chromium-driver``, driven by Selenium)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time

import pytest

pytest.importorskip("fastapi", reason="the web page needs the 'plan' extra")
from fastapi.testclient import TestClient  # noqa: E402

from phalanx.plan import predict  # noqa: E402
from phalanx.plan.web.app import create_app  # noqa: E402
from phalanx.scenario import Scenario, load_scenario  # noqa: E402

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=1400,900")
PLAN = {"rover": {"waypoints_m": [[30.0, 0.0]]},
        "nodes": [{"launch_at_distance_m": 2.0, "target_xy_m": [5.0, 8.0]}]}


@pytest.fixture
def client(tmp_path):
    return TestClient(create_app(tmp_path / "out"))


def test_api_predict_equals_the_library(client):
    res = client.post("/api/predict", json={"scenario": PLAN, "draws": 2})
    assert res.status_code == 200
    expected = predict(Scenario.model_validate(PLAN), draws=2)
    assert res.json()["node_rmse"]["median_m"] == expected.node_rmse.median_m


def test_api_predicts_height_states_on_terrain(client):
    """A plan whose EKF has node heights as states: the page gets the horizontal and the
    3-D node RMSE, as the library gives them."""
    plan = {**PLAN, "terrain": {"kind": "rough", "seed": 3},
            "estimator": {"options": {"node_height": "state"}}}
    res = client.post("/api/predict", json={"scenario": plan, "draws": 1})
    assert res.status_code == 200, res.text
    expected = predict(Scenario.model_validate(plan), draws=1)
    got = res.json()
    assert got["node_rmse_3d"]["median_m"] == expected.node_rmse_3d.median_m
    assert got["node_rmse_3d"]["median_m"] > got["node_rmse"]["median_m"]


@pytest.mark.parametrize(("body", "status"), [
    ("{not json", 422),
    (json.dumps({"scenario": {"rover": {}}}), 422),
    (json.dumps({"scenario": PLAN, "draws": -1}), 422),
    (json.dumps({"scenario": PLAN, "surprise": 1}), 422),
    (json.dumps({"scenario": {**PLAN, "nodes": [{"launch_at_distance_m": 0,
                                                 "target_xy_m": [0, 90]}]}}), 400),
])
def test_bad_requests_get_a_json_4xx_never_a_traceback(client, body, status):
    res = client.post("/api/predict", content=body, headers={"content-type": "application/json"})
    assert res.status_code == status
    assert "error" in res.json() and "Traceback" not in res.text


def test_files_are_written_only_inside_the_output_folder(client, tmp_path):
    for name in ("../escape.toml", "/tmp/escape.toml", ".hidden.toml", "a/b.toml", "x.txt"):
        res = client.post("/api/save", json={"scenario": PLAN, "filename": name})
        assert res.status_code == 422, name
    assert not (tmp_path / "escape.toml").exists()
    res = client.post("/api/save", json={"scenario": PLAN, "filename": "mine.toml"})
    assert res.status_code == 200
    assert load_scenario(tmp_path / "out" / "mine.toml").nodes[0].target_xy_m == (5.0, 8.0)


def test_open_toml_and_job_progress(client):
    assert client.post("/api/open", json={"toml": "rover = 3 ["}).status_code == 400
    assert client.get("/api/scenario/nope").status_code == 404
    job = client.post("/api/montecarlo", json={"scenario": PLAN, "runs": 3}).json()
    for _ in range(200):
        job = client.get(f"/api/jobs/{job['id']}").json()
        if job["status"] != "running":
            break
        time.sleep(0.05)
    assert job["status"] == "done" and job["result"]["runs"] == 3


# --- the real browser ---------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server(tmp_path):
    import uvicorn

    port = _free_port()
    srv = uvicorn.Server(uvicorn.Config(create_app(tmp_path / "out"), host="127.0.0.1",
                                        port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    for _ in range(200):
        if srv.started:
            break
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(timeout=10)


@pytest.fixture
def browser(tmp_path):
    chromium = shutil.which("chromium")
    driver_path = shutil.which("chromedriver")
    if chromium is None or driver_path is None:
        pytest.skip("no Chromium here: install Debian's chromium and chromium-driver "
                    "(.ci/run does); no test step downloads a browser")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    driver = webdriver.Chrome(service=Service(driver_path), options=options)
    yield driver
    driver.quit()


def _wait(driver, condition: str, timeout_s: float = 30.0):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout_s, poll_frequency=0.02).until(
        lambda d: d.execute_script(condition))


def test_page_in_a_real_browser(server, browser, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    browser.get(f"{server}/?scenario=baseline")  # the page's default: 4 geometry draws
    _wait(browser, "return window.phalanxPlan && window.phalanxPlan.predictions >= 1")
    before = browser.find_element(By.ID, "prediction").text
    assert "node RMSE" in before and "median" in before

    # drag the first waypoint 40 px right and 30 px up; the edit-to-answer time seen from
    # outside the page: from the drag's release to the prediction text's change
    waypoint = browser.find_element(By.CSS_SELECTOR, "circle.wp[data-index='0']")
    ActionChains(browser).click_and_hold(waypoint).move_by_offset(20, -15) \
        .move_by_offset(20, -15).perform()
    shown_text = browser.find_element(By.ID, "prediction").get_attribute("textContent")
    released = time.perf_counter()
    ActionChains(browser).release().perform()
    _wait(browser, "return document.getElementById('prediction').textContent !== "
                   f"{json.dumps(shown_text)}")
    outside_s = time.perf_counter() - released
    _wait(browser, "return window.phalanxPlan.predictions >= 2")
    after = browser.find_element(By.ID, "prediction").text
    assert after != before

    # the page's numbers are the library's on the same plan
    plan = Scenario.model_validate_json(
        browser.execute_script("return JSON.stringify(window.phalanxPlan.scenario)"))
    assert plan.rover.waypoints_m != load_scenario("baseline").rover.waypoints_m
    shown = browser.execute_script("return window.phalanxPlan.prediction")
    expected = predict(plan, seed=0)
    assert shown["node_rmse"]["median_m"] == pytest.approx(expected.node_rmse.median_m, rel=1e-12)
    assert shown["rover_rmse"]["p95_m"] == pytest.approx(expected.rover_rmse.p95_m, rel=1e-12)
    assert f"median {expected.node_rmse.median_m:.4f} m" in after

    # add a node by clicking near the drive in "add node" mode
    n_before = len(plan.nodes)
    browser.find_element(By.CSS_SELECTOR, "input[name=mode][value=node]").click()
    svg = browser.find_element(By.ID, "map")
    ActionChains(browser).move_to_element_with_offset(svg, 10, 10).click().perform()
    _wait(browser, "return window.phalanxPlan.predictions >= 3 || window.phalanxPlan.error")
    n_after = browser.execute_script("return window.phalanxPlan.scenario.nodes.length")
    assert n_after == n_before + 1

    # a malformed request from the page's own origin is refused with a JSON 4xx
    status = browser.execute_async_script(
        "const done = arguments[0]; fetch('/api/predict', {method: 'POST', headers: "
        "{'Content-Type': 'application/json'}, body: '{\"scenario\": 3}'})"
        ".then(r => done(r.status));")
    assert status == 422

    # The page's own clock (an edit's event to the new prediction drawn: load, drag, node)
    # and the test's (the drag's release to the text's change, webdriver polling included).
    latencies = browser.execute_script("return window.phalanxPlan.latencies")
    print(f"edit-to-answer in the browser (4 draws, load {os.getloadavg()[0]:.1f}): page "
          f"{[round(x) for x in latencies]} ms; drag release to text change, seen by the "
          f"test, {1000 * outside_s:.0f} ms")
    assert len(latencies) == 3 and latencies[1] <= 1000 * outside_s + 100
    assert browser.save_screenshot(str(tmp_path / "planner.png"))
    assert (tmp_path / "planner.png").stat().st_size > 20_000


def test_terrain_endpoint_gives_the_map_or_nothing(tmp_path):
    """The page draws the scenario's ground: a PNG with its extent on terrain, nothing on
    flat ground."""
    import base64

    from phalanx.plan.web.app import scenario_payload
    from phalanx.scenario import load_scenario

    client = TestClient(create_app(tmp_path))
    crater = client.post("/api/terrain", json={
        "scenario": scenario_payload(load_scenario("crater"))["scenario"]}).json()["terrain"]
    png = base64.b64decode(crater["png"].split(",", 1)[1])
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    x0, x1, y0, y1 = crater["extent_m"]
    assert x1 - x0 > 100 and y1 - y0 > 100
    lo, hi = crater["height_range_m"]
    assert hi - lo > 5.0  # an 8 m deep crater with a 3 m rim
    flat = client.post("/api/terrain", json={
        "scenario": scenario_payload(load_scenario("baseline"))["scenario"]}).json()
    assert flat == {"terrain": None}
    assert client.post("/api/terrain", json={"scenario": {"nodes": 3}}).status_code == 422


def test_page_draws_the_terrain_under_the_plan(server, browser, tmp_path):
    """On the built-in crater the map shows the hillshade under the drive and the legend
    names the terrain; a flat plan shows neither."""
    from selenium.webdriver.common.by import By

    browser.get(f"{server}/?scenario=crater&draws=1")
    _wait(browser, "return window.phalanxPlan && window.phalanxPlan.predictions >= 1")
    _wait(browser, "return document.querySelector('#map image.terrain') !== null")
    legend = browser.find_element(By.ID, "terrain-legend")
    assert legend.is_displayed() and "terrain" in legend.text and " m" in legend.text
    browser.save_screenshot(str(tmp_path / "planner_terrain.png"))
    browser.get(f"{server}/?scenario=baseline&draws=1")
    _wait(browser, "return window.phalanxPlan && window.phalanxPlan.predictions >= 1")
    assert browser.execute_script("return document.querySelector('#map image.terrain')") is None
    assert not browser.find_element(By.ID, "terrain-legend").is_displayed()
