"""A reverse proxy that serves a service under a path prefix the way BlueOS's nginx does, for the prefix tests.

BlueOS's helper (``core/services/helper/main.py``, ``Helper.setup_nginx_route``) writes for an extension::

    location /extensionv2/<name>/ {
        proxy_pass http://127.0.0.1:<port>/;
        proxy_set_header Host $host;
        proxy_set_header X-Real-IP $remote_addr;
        proxy_set_header X-Forwarded-For $proxy_add_x_forwarded_for;
        proxy_set_header X-Forwarded-Proto $scheme;
    }

so this proxy strips the prefix, sends ``Host`` as nginx's ``$host`` (the name **without the port**), adds the
three forwarded headers and no ``X-Forwarded-Host``, passes everything else through and streams the answer as it
comes (the run's event stream). Any path outside the prefix is BlueOS's own site, here a 404: a page that used
an absolute ``/api/...`` URL breaks behind it as it would on the vehicle. Standard library only.
"""

from __future__ import annotations

import http.client
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

#: Hop-by-hop headers (RFC 9110 §7.6.1) and the ones the proxy sets itself: not passed on.
_DROPPED = frozenset({"connection", "keep-alive", "proxy-connection", "te", "trailer", "transfer-encoding",
                      "upgrade", "host"})


class _Handler(BaseHTTPRequestHandler):
    server: PrefixProxy
    protocol_version = "HTTP/1.0"  # the answer ends with the connection: a stream needs no chunking

    def log_message(self, format: str, *args: object) -> None:  # quiet; the test asserts what matters
        pass

    def _forward(self) -> None:
        proxy = self.server
        if not self.path.startswith(proxy.prefix):
            proxy.outside.append(self.path)
            body = b'{"error": "not an extension path (BlueOS itself)"}'
            self.send_response(404)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
            return
        path = "/" + self.path[len(proxy.prefix):]
        length = int(self.headers.get("Content-Length") or 0)
        payload = self.rfile.read(length) if length else None
        headers = {k: v for k, v in self.headers.items() if k.lower() not in _DROPPED}
        host = self.headers.get("Host", "")
        headers["Host"] = host.rpartition(":")[0] if ":" in host and not host.endswith("]") else host  # $host
        headers["X-Real-IP"] = self.client_address[0]
        headers["X-Forwarded-For"] = self.client_address[0]
        headers["X-Forwarded-Proto"] = "http"
        proxy.forwarded.append((self.command, path, headers))
        upstream = http.client.HTTPConnection(proxy.upstream_host, proxy.upstream_port, timeout=60)
        try:
            upstream.request(self.command, path, body=payload, headers=headers)
            answer = upstream.getresponse()
            self.send_response(answer.status, answer.reason)
            for key, value in answer.getheaders():
                if key.lower() not in _DROPPED:
                    self.send_header(key, value)
            self.end_headers()
            while chunk := answer.read1(65536):  # as it arrives: server-sent events must not wait for the end
                self.wfile.write(chunk)
                self.wfile.flush()
        except (ConnectionError, TimeoutError):  # the browser went away mid-stream, or the upstream did
            pass
        finally:
            upstream.close()

    do_GET = do_POST = do_PUT = do_DELETE = _forward


class PrefixProxy(ThreadingHTTPServer):
    """``http://127.0.0.1:PORT<prefix>...`` → ``http://upstream/...`` (module docstring); records what it
    forwarded (method, path, headers) and the paths it refused for being outside the prefix."""

    daemon_threads = True

    def __init__(self, upstream_host: str, upstream_port: int, prefix: str) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.upstream_host, self.upstream_port, self.prefix = upstream_host, upstream_port, prefix
        self.forwarded: list[tuple[str, str, dict[str, str]]] = []
        self.outside: list[str] = []
        self._thread = threading.Thread(target=self.serve_forever, name="prefix-proxy", daemon=True)

    @property
    def url(self) -> str:
        """The service's page through the proxy (ends with the prefix's slash)."""
        return f"http://127.0.0.1:{self.server_address[1]}{self.prefix}"

    def start(self) -> PrefixProxy:
        self._thread.start()
        return self

    def stop(self) -> None:
        self.shutdown()
        self.server_close()
