"""The OpenAPI page at /docs in a real Chromium: it renders the 3.1 schema, offline, and
*Try it out* works once the operator token is given to *Authorize*."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, Locator, Page, Route, expect

from tests.api.live import TOKEN, Console

from .conftest import FAILED, shot


@pytest.fixture
def docs_page(browser: Browser, console: Console, request: pytest.FixtureRequest) -> Iterator[Page]:
    """/docs in a fresh context where every request off the console is refused (a ship has no
    internet), so a script or stylesheet from a CDN would leave the page broken. Uncaught page
    errors and requests that tried to leave fail the test."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    errors: list[str] = []
    outside: list[str] = []

    def _only_the_console(route: Route) -> None:
        if route.request.url.startswith(console.base_url + "/"):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    context.route("**/*", _only_the_console)
    page = context.new_page()
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{console.base_url}/docs")
    yield page
    if request.node.stash.get(FAILED, False):
        shot(page, f"failed-{request.node.name}")
    context.close()
    assert not errors, f"errors on the page: {errors}"
    assert not outside, f"the page asked for things off the console: {outside}"


def _operation(page: Page, method: str, path: str) -> Locator:
    """The operation's block on the Swagger UI page."""
    summary_path = page.locator(
        ".opblock-summary-path", has_text=re.compile(f"^{re.escape(path)}$")
    )
    return page.locator(f".opblock-{method.lower()}", has=summary_path)


def test_docs_render_and_try_it_out_sends_the_token(docs_page: Page) -> None:
    page = docs_page
    state_op = _operation(page, "GET", "/api/state")
    expect(state_op).to_be_visible()
    expect(page.get_by_text("Unable to render this definition")).to_have_count(0)
    for method, path in (
        ("GET", "/api/health"),
        ("POST", "/api/scans"),
        ("POST", "/api/grasps/{grasp_id}/approve"),
        ("POST", "/api/stop"),
    ):
        expect(_operation(page, method, path)).to_be_visible()
    # The lock marks the operations that need the token: all but health.
    expect(_operation(page, "GET", "/api/health").locator(".authorization__btn")).to_have_count(0)
    expect(state_op.locator(".authorization__btn")).to_have_count(1)

    # The token goes in through Authorize, once for every operation.
    page.locator(".auth-wrapper").get_by_role("button", name="Authorize").click()
    dialog = page.locator(".modal-ux")
    expect(dialog).to_contain_text("OperatorToken")
    dialog.get_by_role("textbox").fill(TOKEN)
    dialog.get_by_role("button", name="Apply credentials").click()
    expect(dialog.get_by_role("button", name="Remove authorization")).to_be_visible()
    dialog.get_by_role("button", name="Close").click()

    state_op.locator(".opblock-summary-control").click()
    state_op.get_by_role("button", name="Try it out").click()
    with page.expect_response("**/api/state") as response:
        state_op.get_by_role("button", name="Execute").click()
    assert response.value.status == 200
    assert response.value.request.headers["authorization"] == f"Bearer {TOKEN}"
    live = state_op.locator(".live-responses-table")
    expect(live.locator("tr.response .response-col_status")).to_have_text("200")
    expect(live.locator("tr.response .response-col_description")).to_contain_text('"robot_time_s"')
    shot(page, "docs-try-it-out")
