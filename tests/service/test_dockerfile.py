"""The Dockerfile as a BlueOS extension: its LABELs parse as BlueOS reads them, and the image runs what they say.

Docker cannot run here, so the file itself is checked: the labels BlueOS's Extensions Manager reads (BlueOS
docs, development/extensions "Metadata (Dockerfile)": ``permissions`` valid JSON in the Docker Engine API's
container-create shape, ``version`` SemVer, ``authors`` a list of {name, email}, ``company`` {about, name,
email}, ``type`` one of device-integration/other/tool/example, ``tags`` lowercase with dashes, at most 10,
``readme`` a URL with ``{tag}``), a non-root user, the served port the one the permissions expose, and the
README's manual-install "Custom settings" the same JSON as the label. What names the publisher (project URL,
readme, maintainer) comes from build arguments: the labels are checked with a publisher's values and with the
defaults, which must be valid too and hold no made-up placeholder.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "Dockerfile"
SEMVER = re.compile(r"^\d+\.\d+\.\d+(-[0-9A-Za-z.-]+)?$")


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined as Docker joins them."""
    text = re.sub(r"\\\n", "", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


#: What a publisher passes (Dockerfile header): ``docker build --build-arg NAME=VALUE``.
PUBLISHER = {"PROJECT_URL": "https://github.com/jane/selfosc-mav",
             "README_URL": "https://raw.githubusercontent.com/jane/selfosc-mav/{tag}/README.md",
             "MAINTAINER": "Jane Doe", "MAINTAINER_EMAIL": "jane@example.org"}


def build_args() -> dict[str, str]:
    """The ARGs of the Dockerfile with their defaults."""
    found: dict[str, str] = {}
    for word, rest in instructions():
        if word == "ARG":
            for pair in shlex.split(rest):
                key, _, value = pair.partition("=")
                found[key] = value
    return found


def labels(args: dict[str, str] | None = None) -> dict[str, str]:
    """The LABELs as Docker sets them with the build arguments ``args`` (the rest at their defaults). Docker
    substitutes ``${NAME}`` inside double quotes only; the single-quoted labels here name no variable, so the
    substitution runs on the whole text before the quotes are taken off."""
    values = {**build_args(), **(args or {})}
    found: dict[str, str] = {}
    for word, rest in instructions():
        if word == "LABEL":
            rest = re.sub(r"\$\{(\w+)\}", lambda m: values[m.group(1)], rest)
            for pair in shlex.split(rest):
                key, _, value = pair.partition("=")
                found[key] = value
    return found


def env() -> dict[str, str]:
    found: dict[str, str] = {}
    for word, rest in instructions():
        if word == "ENV":
            found.update(pair.partition("=")[::2] for pair in shlex.split(rest))
    return found


def label_json(name: str, args: dict[str, str] | None = None) -> Any:
    try:
        return json.loads(labels(args)[name])
    except json.JSONDecodeError as exc:
        pytest.fail(f"LABEL {name} is not valid JSON: {exc}")


def test_permissions_expose_the_served_port_on_the_vehicle_network() -> None:
    permissions = label_json("permissions")
    port = env()["SELFOSC_HTTP"].rpartition(":")[2]
    assert f"{port}/tcp" in permissions["ExposedPorts"]
    host = permissions["HostConfig"]
    assert host["NetworkMode"] == "host"  # the MAVLink endpoint on 127.0.0.1 and the page on the vehicle's port
    assert all(isinstance(b, str) and b.count(":") >= 1 for b in host["Binds"])
    assert 0 < host["CpuQuota"] <= host["CpuPeriod"]  # at most one core: the autopilot's router comes first
    assert port != "8088"  # BlueOS's terminal (ttyd) holds 8088 on the vehicle (BlueOS core/compose/compose.yml)
    assert ("EXPOSE", f"{port}/tcp 14551/udp") in instructions()


def test_metadata_labels_have_the_shapes_blueos_reads() -> None:
    found = labels(PUBLISHER)
    assert SEMVER.match(found["version"]), found["version"]
    authors = label_json("authors", PUBLISHER)
    assert authors == [{"name": "Jane Doe", "email": "jane@example.org"}]
    company = label_json("company", PUBLISHER)
    assert set(company) == {"about", "name", "email"} and company["email"] == "jane@example.org"
    assert found["type"] in {"device-integration", "other", "tool", "example"}
    tags = label_json("tags")
    assert 0 < len(tags) <= 10 and all(re.fullmatch(r"[a-z0-9-]+", t) for t in tags)
    assert found["readme"].startswith("https://") and "{tag}" in found["readme"]
    assert label_json("links", PUBLISHER) == {"website": "https://github.com/jane/selfosc-mav"}


def test_labels_without_build_arguments_name_no_one_made_up() -> None:
    """A plain ``docker build .``: every JSON label still parses, and nothing stands in for a publisher."""
    assert set(build_args()) == set(PUBLISHER)
    found = labels()
    for name in ("permissions", "authors", "company", "tags", "links"):
        label_json(name)
    text = json.dumps(found)
    assert "OWNER" not in text and "example.com" not in text and "example.org" not in text
    assert label_json("authors") == [{"name": "selfosc-mav developers", "email": ""}]
    assert found["readme"] == "" and label_json("links") == {"website": ""}


def test_the_project_url_is_blueos_webpage() -> None:
    """PROJECT_URL reaches GET /register_service's "webpage" through the environment (service/blueos.py)."""
    from selfosc_mav.service.blueos import WEBPAGE_ENV

    assert env()[WEBPAGE_ENV] == "${PROJECT_URL}"


def test_image_runs_the_service_as_a_user_on_what_the_labels_say() -> None:
    steps = instructions()
    froms = [rest for word, rest in steps if word == "FROM"]
    assert all(re.match(r"python:3\.1[1-9]-slim", f) for f in froms), froms
    users = [rest for word, rest in steps if word == "USER"]
    assert users and users[-1] not in ("root", "0")
    cmd = json.loads(next(rest for word, rest in reversed(steps) if word == "CMD"))
    line = " ".join(cmd)
    for part in ("selfosc-mav serve", '--connect "$SELFOSC_CONNECT"', '--http "$SELFOSC_HTTP"', "--allow-remote",
                 "--out /data"):
        assert part in line, f"CMD lacks {part!r}: {line}"
    assert env()["SELFOSC_CONNECT"].startswith("udpin:127.0.0.1:14551")
    assert any("selfosc-mav-data:/data" in b for b in label_json("permissions")["HostConfig"]["Binds"])


def test_build_context_holds_what_the_build_copies() -> None:
    ignore = (ROOT / ".dockerignore").read_text().split()
    copied = [src for word, rest in instructions() if word == "COPY" and "--from" not in rest
              for src in rest.split()[:-1]]
    for source in copied:
        assert f"!{source.rstrip('/')}" in [p.rstrip("/") for p in ignore], f".dockerignore leaves out {source}"
        assert (ROOT / source).exists()


def test_readme_custom_settings_are_the_permissions_label() -> None:
    """BlueOS manual install: "Custom settings" is the permissions label without the line continuations."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Web page (selfosc-mav serve)", 1)[1]
    block = re.search(r"```json\n(.*?)```", section, re.S)
    assert block, "the README's web section has no ```json block of custom settings"
    assert json.loads(block.group(1)) == label_json("permissions")


def test_blueos_store_metadata() -> None:
    """blueos/metadata.template.json: what a pull request to the BlueOS Extensions Repository carries
    (repos/<company>/<extension>/metadata.json there), once the publisher's names replace the <...> fields."""
    text = (ROOT / "blueos" / "metadata.template.json").read_text()
    assert set(re.findall(r"<[a-z-]+>", text)) == {"<github-user>", "<docker-user>"}
    meta = json.loads(text.replace("<github-user>", "jane").replace("<docker-user>", "jane"))
    assert set(meta) == {"name", "website", "docker", "description"}
    assert meta["docker"] == "jane/selfosc-mav" and meta["website"].startswith("https://") and meta["description"]
    from selfosc_mav.service.blueos import NAME

    assert meta["name"] == NAME  # the store's name is the sidebar's (GET /register_service)
