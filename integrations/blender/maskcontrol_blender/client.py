"""Talking to `maskcontrol serve`: request bodies, one HTTP call with a timeout, and a background job that
can be cancelled. Standard library only (http.client): nothing to install inside Blender.

`GenerateJob` runs one POST /generate in a daemon thread, so Blender's UI keeps drawing while the server
works; the modal operator polls it. `cancel()` shuts the socket down: the thread's read fails at once, and
the server, seeing its client gone, aborts the generation at its next forward pass. Every request has a
timeout (the socket's, and an overall deadline that `poll` enforces): the add-on never waits forever.

Errors are `ClientError` with one line fit for Blender's status bar: the server unreachable, no answer in
time, an HTTP error with the server's own one-line message (``{"error": ...}``), an answer that is not
JSON.
"""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlsplit

DEFAULT_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT_S = 300.0
SCHEDULES = ("fast", "accurate", "none")
MAX_TEXT_CHARS = 300
MAX_SEED = 2**31 - 1
MAX_RESPONSE_BYTES = 256 * 1024 * 1024  # a 196-frame motion with every file is a few MB
USER_AGENT = "maskcontrol-blender"


class ClientError(Exception):
    """A request that failed, said on one line."""


@dataclass(frozen=True)
class ServerAddress:
    scheme: str
    host: str
    port: int
    base_path: str  # "" or "/prefix" (a server behind a reverse proxy)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}{self.base_path}"


def parse_url(url: str) -> ServerAddress:
    """The server address of a URL such as http://127.0.0.1:8000 (http or https; the port defaults to 80 /
    443; a path is a prefix of the endpoints)."""
    text = (url or "").strip()
    if not text:
        raise ClientError("the server URL is empty (the default is http://127.0.0.1:8000)")
    if "://" not in text:
        text = "http://" + text
    try:
        parts = urlsplit(text)
        port = parts.port
    except ValueError as error:
        raise ClientError(f"bad server URL {url!r}: {error}") from None
    if parts.scheme not in ("http", "https"):
        raise ClientError(f"bad server URL {url!r}: use http:// or https://")
    if not parts.hostname:
        raise ClientError(f"bad server URL {url!r}: no host")
    if parts.query or parts.fragment:
        raise ClientError(f"bad server URL {url!r}: no query or fragment, please")
    if port is None:
        port = 443 if parts.scheme == "https" else 80
    return ServerAddress(parts.scheme, parts.hostname, port, parts.path.rstrip("/"))


def build_request(
    text: str,
    *,
    length: int,
    seed: int = 0,
    schedule: str = "fast",
    control: dict | None = None,
    formats: tuple[str, ...] = ("json",),
) -> dict:
    """The JSON body of POST /generate, checked against the server's limits (ClientError otherwise)."""
    text = (text or "").strip()
    if not text:
        raise ClientError("the prompt is empty: say what the person does")
    if len(text) > MAX_TEXT_CHARS:
        raise ClientError(f"the prompt has {len(text)} characters; the server takes at most {MAX_TEXT_CHARS}")
    if isinstance(length, bool) or not isinstance(length, int) or not 40 <= length <= 196:
        raise ClientError(f"the length must be 40..196 frames (20 fps), got {length!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ClientError(f"the seed must be 0..{MAX_SEED}, got {seed!r}")
    if schedule not in SCHEDULES:
        raise ClientError(f"the schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    body: dict = {
        "text": text,
        "length": length,
        "seed": seed,
        "schedule": schedule,
        "formats": list(formats),
    }
    if control is not None:
        body["control"] = control
    return body


def _one_line(text: str, limit: int = 300) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def error_message(status: int, body: bytes) -> str:
    """The one line to show for an HTTP error: the server's {"error": ...} when it sent one."""
    detail = ""
    try:
        payload = json.loads(body.decode("utf-8"))
        if isinstance(payload, dict) and isinstance(payload.get("error"), str):
            detail = payload["error"]
        elif isinstance(payload, dict) and "detail" in payload:  # another FastAPI app
            detail = json.dumps(payload["detail"])
    except (UnicodeDecodeError, ValueError):
        detail = body[:200].decode("utf-8", errors="replace")
    if status == 503:
        prefix = "the server is busy or shutting down (HTTP 503)"
    elif status in (400, 413, 422):
        prefix = f"the server refused the request (HTTP {status})"
    else:
        prefix = f"the server failed (HTTP {status})"
    return _one_line(f"{prefix}: {detail}" if detail.strip() else prefix)


def request_json(
    address: ServerAddress | str,
    method: str,
    path: str,
    body: dict | None = None,
    *,
    timeout: float = DEFAULT_TIMEOUT_S,
    on_connection: Callable[[http.client.HTTPConnection], None] | None = None,
    is_cancelled: Callable[[], bool] = lambda: False,
) -> dict:
    """One HTTP request with a JSON answer (ClientError for anything else). `on_connection` receives the
    connection before it is used (so another thread can close it: `GenerateJob.cancel`)."""
    if isinstance(address, str):
        address = parse_url(address)
    kind = http.client.HTTPSConnection if address.scheme == "https" else http.client.HTTPConnection
    connection = kind(address.host, address.port, timeout=timeout)
    data = None if body is None else json.dumps(body, allow_nan=False).encode("utf-8")
    headers = {"Accept": "application/json", "User-Agent": USER_AGENT}
    if data is not None:
        headers["Content-Type"] = "application/json"
    try:
        connection.connect()
        if on_connection is not None:
            on_connection(connection)
        if is_cancelled():
            raise ClientError("cancelled")
        connection.request(method, address.base_path + path, body=data, headers=headers)
        response = connection.getresponse()
        payload = response.read(MAX_RESPONSE_BYTES + 1)
        status = response.status
    except TimeoutError:  # socket.timeout is TimeoutError since Python 3.10
        if is_cancelled():
            raise ClientError("cancelled") from None
        raise ClientError(
            f"no answer from the server at {address.url} within {timeout:g} s "
            "(raise the timeout, or ask for a shorter motion or the fast schedule)"
        ) from None
    except ConnectionRefusedError:
        raise ClientError(
            f"cannot reach the server at {address.url}: connection refused (is `maskcontrol serve` running?)"
        ) from None
    except socket.gaierror as error:
        raise ClientError(f"cannot reach the server at {address.url}: {error.strerror or error}") from None
    except (OSError, http.client.HTTPException) as error:
        if is_cancelled():
            raise ClientError("cancelled") from None
        reason = getattr(error, "strerror", None) or str(error) or type(error).__name__
        raise ClientError(_one_line(f"the connection to {address.url} failed: {reason}")) from None
    finally:
        connection.close()
    if is_cancelled():
        raise ClientError("cancelled")
    if len(payload) > MAX_RESPONSE_BYTES:
        raise ClientError(f"the server's answer is larger than {MAX_RESPONSE_BYTES // 2**20} MB")
    if status != 200:
        raise ClientError(error_message(status, payload))
    try:
        answer = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ClientError(
            f"the answer of {address.url}{path} is not JSON: is this a maskcontrol server?"
        ) from None
    if not isinstance(answer, dict):
        raise ClientError(f"the answer of {address.url}{path} is not a JSON object")
    return answer


def server_info(url: str, timeout: float = 5.0) -> dict:
    """GET /info (the model, the schedules and limits): a quick check that the server is there."""
    return request_json(url, "GET", "/info", timeout=timeout)


class GenerateJob:
    """One POST /generate in a daemon thread; `poll()` from Blender's timer, `cancel()` from a button.

    The socket times out after `timeout` s of silence (the server answers only when the motion is done, so
    that is the whole generation), and `poll` gives up `grace_s` later whatever the thread is doing."""

    def __init__(self, url: str, body: dict, *, timeout: float = DEFAULT_TIMEOUT_S, grace_s: float = 5.0):
        if not (isinstance(timeout, (int, float)) and 1 <= timeout <= 3600):
            raise ClientError(f"the timeout must be 1..3600 s, got {timeout!r}")
        self.address = parse_url(url)
        self.body = body
        self.timeout = float(timeout)
        self.grace_s = float(grace_s)
        self.result: dict | None = None
        self.error: str | None = None
        self.started_at: float | None = None
        self.finished_at: float | None = None
        self._lock = threading.Lock()
        self._connection: http.client.HTTPConnection | None = None
        self._cancelled = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="maskcontrol-generate", daemon=True)

    # ------------------------------------------------------------------------------------------- thread

    def _keep(self, connection: http.client.HTTPConnection) -> None:
        with self._lock:
            self._connection = connection

    def _run(self) -> None:
        try:
            result = request_json(
                self.address,
                "POST",
                "/generate",
                self.body,
                timeout=self.timeout,
                on_connection=self._keep,
                is_cancelled=self._cancelled.is_set,
            )
            self._finish(result, None)
        except ClientError as error:
            self._finish(None, str(error))
        except Exception as error:  # a bug: still a message, never a dead job
            self._finish(None, _one_line(f"the request failed: {type(error).__name__}: {error}"))

    def _finish(self, result: dict | None, error: str | None) -> None:
        with self._lock:
            if self._done.is_set():
                return
            self.result, self.error = result, error
            self.finished_at = time.monotonic()
            self._done.set()

    # ---------------------------------------------------------------------------------------- the caller

    def start(self) -> GenerateJob:
        self.started_at = time.monotonic()
        self._thread.start()
        return self

    @property
    def elapsed(self) -> float:
        if self.started_at is None:
            return 0.0
        end = self.finished_at if self.finished_at is not None else time.monotonic()
        return end - self.started_at

    @property
    def done(self) -> bool:
        return self._done.is_set()

    @property
    def cancelled(self) -> bool:
        return self._cancelled.is_set()

    def poll(self) -> bool:
        """True once the job has an outcome (`result` or `error`); past the deadline it fails the job."""
        if not self._done.is_set() and self.elapsed > self.timeout + self.grace_s:
            self._abort()
            self._finish(None, f"no answer from the server at {self.address.url} within {self.timeout:g} s")
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the job is done (background mode, scripts) or `timeout` s have passed; then `poll`."""
        limit = self.timeout + self.grace_s if timeout is None else timeout
        self._done.wait(max(0.0, limit - self.elapsed))
        return self.poll()

    def cancel(self) -> None:
        """Stop waiting: the socket is shut down, the job ends with the error "cancelled" at once."""
        self._cancelled.set()
        self._abort()
        self._finish(None, "cancelled")

    def _abort(self) -> None:
        with self._lock:
            connection = self._connection
        if connection is None:
            return
        sock = getattr(connection, "sock", None)
        try:
            if sock is not None:
                sock.shutdown(socket.SHUT_RDWR)  # wakes the thread's blocking read at once
        except OSError:
            pass
        try:
            connection.close()
        except OSError:
            pass
