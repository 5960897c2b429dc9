"""The page's files themselves (selfosc_mav/service/static): offline, complete, and wired to the token.

The boat has no internet: nothing may load from another host (no CDN, no web fonts, no analytics); every
script and stylesheet the page names is in the folder; the token placeholder the service fills in is where the
page reads it; and every POST the scripts make carries it.
"""

from __future__ import annotations

import re
from pathlib import Path

STATIC = Path(__file__).resolve().parents[2] / "selfosc_mav" / "service" / "static"
PAGE = STATIC / "index.html"


def test_nothing_loads_from_another_host() -> None:
    for path in sorted(STATIC.iterdir()):
        text = path.read_text()
        assert not re.search(r"(src|href)\s*=\s*[\"'](https?:)?//", text), f"{path.name} loads from another host"
        assert not re.search(r"url\(\s*[\"']?(https?:)?//", text), f"{path.name} loads a remote resource"
        assert "@import" not in text and "fonts.googleapis" not in text, path.name
        assert not re.search(r"fetch\(\s*[\"'`]https?:", text), f"{path.name} fetches from another host"


def test_every_file_the_page_names_is_there() -> None:
    html = PAGE.read_text()
    named = re.findall(r"(?:src|href)=\"static/([^\"]+)\"", html)
    assert {"plot.js", "app.js", "result.js", "history.js", "style.css"} <= set(named)
    for name in named:
        assert (STATIC / name).is_file(), f"index.html names static/{name}, which is not in {STATIC}"


def test_every_url_is_relative_to_the_page() -> None:
    """Under a proxy's path prefix (BlueOS: /extensionv2/selfoscmav/) a URL starting with "/" leaves the prefix
    and reaches the proxy's own site; only page-relative ones stay with the service (the prefix itself:
    test_proxy_prefix.py)."""
    for path in sorted(STATIC.iterdir()):
        text = path.read_text()
        assert not re.search(r"(?:src|href|action)\s*=\s*[\"']/(?!/)", text), f"{path.name}: an absolute path"
        assert not re.search(r"[\"'`]/(?:api|static)/", text), f"{path.name}: an absolute /api or /static URL"


def test_token_placeholder_and_every_post_carries_it() -> None:
    html = PAGE.read_text()
    assert '<meta name="selfosc-token" content="{{CSRF_TOKEN}}">' in html
    scripts = "".join((STATIC / name).read_text() for name in ("app.js", "result.js", "history.js"))
    assert 'querySelector(\'meta[name="selfosc-token"]\').content' in scripts
    assert 'init.headers["X-Selfosc-Token"] = TOKEN' in scripts
    # every state change goes through api() (which adds the header): no other fetch sends a method
    assert re.findall(r'api\("POST", "([^"]+)"', scripts) and not re.search(r"method:\s*\"POST\"", scripts)
    assert set(re.findall(r'api\("POST", "([^"]+)"', scripts)) == {"api/runs", "api/runs/current/stop",
                                                                  "api/restore"}
