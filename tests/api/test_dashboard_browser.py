"""The dashboard in a real headless browser: Debian's Chromium driven by Playwright.

A real uvicorn serves the app and a real ``placeit worker`` runs the jobs
(``tests/api/api_e2e_testing.py``). The browser logs in through the form, sees the
form show the API's errors, starts a small job from the form, watches its evaluation
counter advance on the job page (pushed by the event stream, no reload), opens the
finished dataset and its report, and never sees another key's job or dataset.

Screenshots go to the test's tmp folder; with ``PLACEIT_SCREENSHOTS=DIR`` the two
README images (``dashboard.png``, ``report.png``, palette PNGs) are also written to
DIR (``PLACEIT_SCREENSHOTS=docs/images`` refreshes the committed ones).
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from placeit.api.keys_cli import create_key
from tests.api.api_e2e_testing import Stack, running_stack
from tests.api.api_testing import cube_stl, flat_obj

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
]
VIEWPORT: Any = {"width": 1200, "height": 820}
BUDGET = 3000
JOB_TIMEOUT_MS = 150_000
MAX_README_IMAGE_BYTES = 300_000

if not CHROMIUM.exists():
    pytest.skip(
        f"Debian's chromium is not installed ({CHROMIUM} is missing; .ci/run installs it "
        "with apt-get install chromium)",
        allow_module_level=True,
    )
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")

pytestmark = pytest.mark.slow


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    with running_stack(tmp_path / "stack") as running:
        yield running


def _other_key(stack: Stack) -> str:
    url = f"sqlite:///{stack.data_dir / 'catalog.sqlite'}"
    return str(create_key("other", data_dir=stack.data_dir, database_url=url)["key"])


def _api(stack: Stack, key: str) -> httpx.Client:
    return httpx.Client(
        base_url=stack.base_url, headers={"Authorization": f"Bearer {key}"}, timeout=60.0
    )


def _wait_job(client: httpx.Client, job_id: str, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job = dict(client.get(f"/v1/jobs/{job_id}").json())
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return job
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job_id} did not finish: {job}")
        time.sleep(0.5)


def _payload(name: str, mime_type: str, data: bytes) -> Any:
    """A file for ``set_input_files`` (Playwright's ``FilePayload``)."""
    return [{"name": name, "mimeType": mime_type, "buffer": data}]


def _number(page: Any, selector: str, attribute: str) -> int:
    return int(page.get_attribute(selector, attribute) or 0)


def _wait_for(page: Any, condition: Any, timeout_ms: int = JOB_TIMEOUT_MS) -> int:
    """Polls ``condition`` (Python reads of the DOM: the pages' CSP forbids eval'd waits).

    Returns:
        The evaluation counter shown when the condition held.
    """
    waited = 0
    while not condition():
        if waited > timeout_ms:
            raise TimeoutError(f"the page did not get there in {timeout_ms} ms")
        page.wait_for_timeout(200)
        waited += 200
    return _number(page, "#evaluations", "data-value")


def _shoot(page: Any, folder: Path, name: str, *, readme: bool = True) -> Path:
    """A viewport screenshot in ``folder`` (and a small palette copy for the README)."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.png"
    page.screenshot(path=str(path), full_page=not readme)
    wanted = os.environ.get("PLACEIT_SCREENSHOTS")
    if wanted and readme:
        out = Path(wanted) / f"{name}.png"
        out.parent.mkdir(parents=True, exist_ok=True)
        with Image.open(path) as image:
            small = image.convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT)
            small.save(out, format="PNG", optimize=True)
        assert out.stat().st_size < MAX_README_IMAGE_BYTES, out
    return path


def test_the_dashboard_in_a_real_browser(stack: Stack, tmp_path: Path) -> None:
    from playwright.sync_api import expect, sync_playwright

    shots = tmp_path / "screenshots"
    other = _api(stack, _other_key(stack))
    mine = _api(stack, stack.key)
    # Another key's small job, queued first: the worker runs it while the browser logs in.
    tiny = {"scenario": "mug-on-table", "method": "rand_sample", "budget": 50,
            "dr": {"trials": 1}, "report": False, "search": {"batch_size": 50}}  # fmt: skip
    other_job = other.post("/v1/jobs", json=tiny).json()
    refused_flat = mine.post("/v1/meshes", files={"file": ("flat.obj", flat_obj())}).json()
    refused_budget = mine.post(
        "/v1/jobs", json={"scenario": "mug-on-table", "method": "rand_sample", "budget": 0}
    ).json()
    csp_violations: list[str] = []

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport=VIEWPORT)
            page = context.new_page()
            page.set_default_timeout(30_000)
            page.on(
                "console",
                lambda m: (
                    csp_violations.append(m.text) if "Content Security Policy" in m.text else None
                ),
            )

            # --- /docs renders the OpenAPI 3.1 document offline (Swagger UI 5, not 4)
            assert mine.get("/openapi.json").json()["openapi"].startswith("3.1")
            external: list[str] = []
            page.on(
                "request",
                lambda r: external.append(r.url) if not r.url.startswith(stack.base_url) else None,
            )
            page.goto(f"{stack.base_url}/docs")
            post_jobs = page.locator(
                ".opblock.opblock-post:has(.opblock-summary-path[data-path='/v1/jobs'])"
            )
            expect(post_jobs).to_be_visible()
            expect(post_jobs).to_contain_text("Submit")
            expect(page.locator("body")).not_to_contain_text("Unable to render")
            assert page.locator(".opblock").count() >= 10
            assert external == [], external
            _shoot(page, shots, "docs", readme=False)

            # --- log in: the form, then the page asked for
            page.goto(f"{stack.base_url}/ui/jobs/new")
            expect(page).to_have_url(re.compile(r"/ui/login\?next=/ui/jobs/new$"))
            page.fill("#key", "not-a-key")
            page.click("button[type=submit]")
            expect(page.locator("#login-error")).to_contain_text("invalid_api_key")
            page.fill("#key", stack.key)
            page.click("button[type=submit]")
            expect(page).to_have_url(re.compile(r"/ui/jobs/new$"))
            cookies = {c["name"]: c for c in context.cookies()}
            assert cookies["placeit_key"]["httpOnly"] is True
            assert cookies["placeit_key"]["sameSite"] == "Strict"
            assert page.evaluate("document.cookie") == ""  # scripts never see the key

            # --- the form shows the API's own errors: a flat mesh, then a zero budget
            page.check("input[name=source][value=upload]")
            page.set_input_files(
                "#mesh-file",
                files=_payload("flat.obj", "text/plain", flat_obj()),
            )
            page.click("#start")
            error = page.locator("#form-error")
            expect(error).to_be_visible()
            expect(error).to_contain_text(f"Upload refused (422 {refused_flat['error']['code']})")
            expect(error).to_contain_text(refused_flat["error"]["message"])
            page.set_input_files(
                "#mesh-file",
                files=_payload("cube.stl", "model/stl", cube_stl()),
            )
            page.fill("#scenario-name", "cube-on-table")
            page.fill("#budget", "0")
            page.check("#qdgp")  # the QDGP toggle adds qdgp: {} to the job sent
            expect(page.locator("#request-preview")).to_contain_text('"qdgp": {}')
            with page.expect_request(
                lambda r: r.url.endswith("/ui/api/jobs") and r.method == "POST"
            ) as sent:
                page.click("#start")
            assert sent.value.post_data_json["qdgp"] == {}
            assert sent.value.post_data_json["budget"] == 0
            expect(error).to_contain_text(refused_budget["error"]["message"])
            expect(error).to_contain_text("Job refused (422")
            expect(page.locator("#budget")).to_have_class(re.compile(r"\binvalid\b"))
            expect(page.locator("#mesh-report")).to_contain_text("Uploaded cube.stl")
            page.uncheck("#qdgp")
            expect(page.locator("#request-preview")).not_to_contain_text("qdgp")
            page.click("#start")  # again: the same mesh and scenario are reused
            expect(error).to_be_visible()  # hidden by the submit, shown by the answer
            expect(error).to_contain_text("Job refused (422")
            _shoot(page, shots, "new_job", readme=False)
            assert mine.get("/v1/jobs").json()["items"] == []  # nothing was queued
            scenarios = mine.get("/v1/scenarios").json()["items"]
            assert [s["name"] for s in scenarios] == ["cube-on-table"]

            # --- start the job from the form: a built-in scenario, small batches
            page.check("input[name=source][value=builtin]")
            page.select_option("#scenario", "mug-on-table")
            page.select_option("#method", "rand_sample")
            page.fill("#budget", str(BUDGET))
            page.fill("#dr-trials", "2")
            page.fill("#advanced", json.dumps({"search": {"batch_size": 25}}))
            expect(page.locator("#request-preview")).to_contain_text('"batch_size": 25')
            page.click("#start")
            page.wait_for_url(re.compile(r"/ui/jobs/[0-9a-f]{32}$"))
            job_id = page.url.rsplit("/", 1)[1]
            submitted = mine.get(f"/v1/jobs/{job_id}").json()
            assert (submitted["scenario"], submitted["method"], submitted["budget"]) == (
                "mug-on-table",
                "rand_sample",
                BUDGET,
            )

            # --- the counter advances on the page while the job runs (event stream)
            navigations: list[str] = []
            page.on("framenavigated", lambda f: navigations.append(f.url))
            first = _wait_for(page, lambda: _number(page, "#evaluations", "data-value") > 0)
            later = _wait_for(page, lambda: _number(page, "#evaluations", "data-value") > first)
            assert 0 < first < later <= BUDGET
            assert navigations == [], "the counter must advance without a reload"
            assert page.locator("#evaluations").inner_text().replace("\u202f", "") == str(later)
            assert int(page.get_attribute("#curve", "data-points") or 0) >= 3
            assert int(page.get_attribute("#bar", "value") or 0) == later
            _wait_for(
                page,
                lambda: (
                    _number(page, "#evaluations", "data-value") >= BUDGET // 2
                    or page.inner_text("#stage") != "search"
                ),
            )
            _shoot(page, shots, "dashboard")

            # --- it finishes: the page shows the dataset and the report's curve
            expect(page.locator("#job-status .badge")).to_have_text(
                "succeeded", timeout=JOB_TIMEOUT_MS
            )
            done = mine.get(f"/v1/jobs/{job_id}").json()
            assert done["status"] == "succeeded", (done, stack.logs())
            link = page.locator("#dataset-anchor")
            expect(link).to_have_text(done["dataset_id"], timeout=10_000)
            expect(page.locator("#curve-caption")).to_contain_text("from the dataset's report")

            # --- the dataset page: counts, renders, downloads; then the report
            link.click()
            expect(page).to_have_url(re.compile(rf"/ui/datasets/{done['dataset_id']}$"))
            detail = mine.get(f"/v1/datasets/{done['dataset_id']}").json()
            placements = detail["counts"]["placements"]
            shown = f"{placements:,}".replace(",", "\u202f")
            expect(page.locator("#placements")).to_have_text(shown)
            examples = page.locator("img[src$='/report/figures/examples.png']")
            expect(examples).to_be_visible()
            assert examples.evaluate("img => img.naturalWidth") > 100
            href = page.get_attribute("a[href$='/files/placements.parquet']", "href")
            download = context.request.get(f"{stack.base_url}{href}")
            assert download.status == 200
            url = next(f["url"] for f in detail["files"] if f["name"] == "placements.parquet")
            assert download.body() == mine.get(url).content
            _shoot(page, shots, "dataset", readme=False)
            page.click("#open-report")
            expect(page).to_have_url(re.compile(rf"/ui/datasets/{done['dataset_id']}/report$"))
            report = page.frame_locator("#report-frame")
            expect(report.locator("h1").first).to_contain_text("Placeit report: mug-on-table")
            expect(report.locator("img[alt='coverage curve']")).to_be_visible()
            expect(report.locator("body")).not_to_contain_text(str(stack.data_dir))
            report.locator("a[href='#heatmap']").click()  # in-page links work in the frame
            expect(report.locator("img[alt='contact heatmap']")).to_be_in_viewport()
            _shoot(page, shots, "report")

            # --- another key's job and dataset never appear
            other_done = _wait_job(other, other_job["id"])
            assert other_done["status"] == "succeeded", (other_done, stack.logs())
            page.goto(f"{stack.base_url}/ui/jobs")
            rows = page.locator("tr[data-job]")
            expect(rows).to_have_count(1)
            assert rows.first.get_attribute("data-job") == job_id
            expect(rows.first.locator("[data-field=status]")).to_have_text("succeeded")
            _shoot(page, shots, "jobs", readme=False)
            assert other_job["id"][:8] not in page.content()
            answer = page.goto(f"{stack.base_url}/ui/jobs/{other_job['id']}")
            assert answer is not None and answer.status == 404
            expect(page.locator("#error-code")).to_have_text("job_not_found")
            page.goto(f"{stack.base_url}/ui/datasets")
            expect(page.locator("tr[data-dataset]")).to_have_count(1)
            assert other_done["dataset_id"][:8] not in page.content()
            answer = page.goto(f"{stack.base_url}/ui/datasets/{other_done['dataset_id']}/report")
            assert answer is not None and answer.status == 404

            # --- log out: the pages ask for the key again
            page.goto(f"{stack.base_url}/ui/jobs")
            page.click("text=Log out")
            expect(page).to_have_url(re.compile(r"/ui/login\?reason=logged_out$"))
            page.goto(f"{stack.base_url}/ui/jobs")
            expect(page).to_have_url(re.compile(r"/ui/login\?next=/ui/jobs$"))
        finally:
            browser.close()
            other.close()
            mine.close()
    assert csp_violations == []
    assert sorted(p.name for p in shots.iterdir()) == [
        "dashboard.png",
        "dataset.png",
        "docs.png",
        "jobs.png",
        "new_job.png",
        "report.png",
    ]
