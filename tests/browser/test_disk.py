"""The data disk on the page: the data folder's size and free space in Telemetry, and the
alert when free space is below the floor (`recording.min_free_mb`, set absurdly high here)."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, Page, expect

from server.config import Config
from tests.api.live import TOKEN, running_console

from .conftest import shot


@pytest.fixture(scope="module")
def low_disk_page(
    browser: Browser, browser_config: Config, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Page]:
    data = tmp_path_factory.mktemp("low-disk")
    recording = data / "scans" / "20200101T000000-0001" / "recording.mcap"
    recording.parent.mkdir(parents=True)
    with open(recording, "wb") as fh:
        fh.truncate(3_000_000)
    cfg = browser_config.replace(**{"server.data_dir": str(data), "recording.min_free_mb": 1e9})
    with running_console(cfg) as console:
        context = browser.new_context(viewport={"width": 1280, "height": 720})
        page = context.new_page()
        page.goto(f"{console.base_url}/?token={TOKEN}")
        yield page
        context.close()


def test_telemetry_shows_the_data_folder_and_alerts_below_the_floor(low_disk_page: Page) -> None:
    page = low_disk_page
    expect(page.get_by_label("Data folder size")).to_have_text("3 MB")
    free = page.get_by_label("Free space on the data disk")
    expect(free).to_have_text(re.compile(r"^\d+(\.\d)? (MB|GB) · LOW$"))
    expect(free).to_have_class(re.compile(r"\bbad\b"))
    expect(page.get_by_label("Alerts")).to_contain_text("Data disk nearly full")
    expect(page.get_by_label("Alerts")).to_contain_text("Scans and grasps run without recordings")
    shot(page, "disk-low")
