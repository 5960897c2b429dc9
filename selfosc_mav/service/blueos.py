"""What the service tells BlueOS about itself: the answer to ``GET /register_service``.

BlueOS's helper service (``core/services/helper/main.py``, ``Helper.detect_service``) scans the TCP ports that
listen on 0.0.0.0 or ``::``; for each one whose ``GET /`` answers it asks ``GET /register_service`` and parses
the JSON as its ``ServiceMetadata``: ``name``, ``description``, ``icon``, ``company``, ``version``, ``webpage``
and ``api`` are required strings; ``route``, ``new_page``, ``extra_query``, ``avoid_iframes``,
``works_in_relative_paths`` and ``extras`` optional. A port whose answer does not parse gets no sidebar entry.
The helper then writes an nginx route for the service, ``location /extensionv2/<sanitized name>/`` with
``proxy_pass http://127.0.0.1:<port>/`` (``Helper.setup_nginx_route``; the sanitized name is ``name`` lowercased
without anything but a-z and 0-9), and the frontend (``App.vue``, ``createExtensionAddress``) opens the page in
an iframe at that path when ``works_in_relative_paths`` is true (else at ``/extension/<name>``, a frame of
``http://vehicle:<port>/``); behind BlueOS Cloud's web proxy only the relative-path ones are offered at all.
The page's URLs are all relative (static/app.js), so it works there (tests/service/test_proxy_prefix.py).
"""

from __future__ import annotations

import os
import re
from typing import Any

from selfosc_mav import __version__

__all__ = ["NAME", "WEBPAGE_ENV", "proxy_prefix", "registration"]

#: The sidebar's title; BlueOS's route is /extensionv2/selfoscmav/ (:func:`proxy_prefix`).
NAME = "selfosc-mav"
#: The project's web address, when the image was built with one (Dockerfile ``PROJECT_URL``); BlueOS wants a
#: string, so it is "" when unknown rather than a made-up address.
WEBPAGE_ENV = "SELFOSC_WEBPAGE"
#: A Material Design Icons name (BlueOS's sidebar draws ``mdi-*`` names; a path starting with "/" would be
#: fetched from the service).
ICON = "mdi-sine-wave"


def registration() -> dict[str, Any]:
    """The ``GET /register_service`` answer (the helper's ``ServiceMetadata``, module docstring)."""
    return {
        "name": NAME,
        "description": "Tune heading and depth hold by relay self-oscillation: identify the vehicle, design an "
                       "I-PD, write it with a backup, verify it by a step; restore any backup.",
        "icon": ICON,
        "company": NAME,  # no company stands behind it: the project's own name (the Dockerfile's company label)
        "version": __version__,
        "webpage": os.environ.get(WEBPAGE_ENV, ""),
        "api": "",  # no OpenAPI document is served (README "Web page" lists the API)
        "new_page": False,  # the page fits BlueOS's frame
        "works_in_relative_paths": True,
    }  # fmt: skip


def proxy_prefix(name: str = NAME) -> str:
    """The path BlueOS's nginx serves the service under: ``/extensionv2/<name without anything but a-z0-9>/``
    (the helper's ``re.sub(r"[^a-z0-9]", "", name.lower())``)."""
    return f"/extensionv2/{re.sub(r'[^a-z0-9]', '', name.lower())}/"
