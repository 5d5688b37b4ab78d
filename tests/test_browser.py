"""The browser check itself (``tests/browser.py``): on small pages made here, it
sees a missing image, a console error and an uncaught exception, passes a
clean page, and captures the whole page at 1280 px wide."""
from __future__ import annotations

import struct
import zlib

import pytest
from PIL import Image

from tests.browser import WIDTH, find_chromium, load_page


def png(width: int, height: int) -> bytes:
    """A red RGB PNG, written by hand so that the page's images depend on nothing."""
    rows = b"".join(b"\x00" + b"\xff\x00\x00" * width for _ in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def page(folder, body: str):
    (folder / "red.png").write_bytes(png(40, 30))
    path = folder / "index.html"
    path.write_text(f"<!doctype html><html><head><meta charset='utf-8'></head><body>{body}</body></html>",
                    encoding="utf-8")
    return path


@pytest.mark.browser
def test_a_clean_page_passes_and_is_captured_whole(tmp_path, chromium):
    path = page(tmp_path, '<img src="red.png"><div style="height: 3000px"></div><p>end</p>')
    view = load_page(path, tmp_path / "shot.png", chromium)
    assert view.images == [{"src": "red.png", "naturalWidth": 40, "complete": True}]
    assert view.broken_images == [] and view.errors == []
    assert view.height > 3000
    with Image.open(view.screenshot) as shot:
        assert shot.size == (WIDTH, view.height)
        assert shot.convert("RGB").getpixel((20, 15))[:3] == (255, 0, 0)  # the image, drawn at the top left


@pytest.mark.browser
def test_a_missing_image_is_broken_and_its_load_an_error(tmp_path, chromium):
    view = load_page(page(tmp_path, '<img src="red.png"><img src="missing.png">'), binary=chromium)
    assert view.broken_images == ["missing.png"]
    assert len(view.errors) == 1 and "missing.png" in view.errors[0] and "ERR_FILE_NOT_FOUND" in view.errors[0]


@pytest.mark.browser
def test_console_errors_and_uncaught_exceptions_are_errors(tmp_path, chromium):
    script = "<script>console.log('fine'); console.error('boom'); undefined_function();</script>"
    view = load_page(page(tmp_path, '<img src="red.png">' + script), binary=chromium)
    assert view.broken_images == []
    assert view.errors[0] == "console.error: boom"
    assert len(view.errors) == 2 and "undefined_function is not defined" in view.errors[1]


def test_without_chromium_there_is_none_to_find(monkeypatch, tmp_path):
    monkeypatch.delenv("FINGER_CHROMIUM", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    assert find_chromium() is None
