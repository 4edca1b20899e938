"""Tests of `maskcontrol serve` (maskcontrol.apps.server) on the tiny model: the endpoints and their OpenAPI
description, a generation over a real loopback socket (FK-consistent arrays, control errors, BVH and npz
files), one-line errors for bad input (never a 500), the bounded queue under concurrent clients, and that a
client who disconnects leaves no work running (queued: never started; running: aborted)."""

from __future__ import annotations

import base64
import io
import json
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import torch

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

import uvicorn  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from maskcontrol.apps import cli  # noqa: E402
from maskcontrol.apps import server as server_module  # noqa: E402
from maskcontrol.apps.server import MotionServer, allowed_hosts_for, create_app  # noqa: E402
from maskcontrol.apps.web import limits  # noqa: E402
from maskcontrol.generation.pipeline import MaskControlPipeline  # noqa: E402
from maskcontrol.motion import skeleton as sk  # noqa: E402
from maskcontrol.motion.quaternion import quat_to_matrix  # noqa: E402
from maskcontrol.motion.rig import forward_kinematics  # noqa: E402

LENGTH = 48  # short motions keep the suite fast
QUICK = {"text": "a person walks forward", "length": 40, "schedule": "none"}
CONTROL = {
    "targets": [
        {
            "joint": "pelvis",
            "frames": [0, 16, 32, 47],
            "positions": [[0, 0.92, 0], [0, 0.92, 0.5], [0, 0.92, 1.0], [0, 0.92, 1.4]],
        },
        {"joint": "right_wrist", "frame": 24, "position": [-0.35, 1.3, 0.9]},
    ]
}


# ------------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def pipe(tiny_model_dir) -> MaskControlPipeline:
    pipe = MaskControlPipeline.from_pretrained(tiny_model_dir)
    pipe.text_encoder  # noqa: B018 - loaded once, not in the first test's timing
    return pipe


@pytest.fixture(scope="module")
def server(pipe, tiny_model_dir) -> Iterator[MotionServer]:
    server = MotionServer(pipe, model_label=str(tiny_model_dir), max_queue=8)
    yield server
    server.close()


@pytest.fixture(scope="module")
def client(server) -> Iterator[TestClient]:
    with TestClient(create_app(server)) as client:
        yield client


@contextmanager
def live_server(server: MotionServer, **app_options) -> Iterator[str]:
    """The app served by uvicorn in a thread on a free 127.0.0.1 port; yields its base URL."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(create_app(server, **app_options), log_level="warning", lifespan="on")
    uv = uvicorn.Server(config)
    thread = threading.Thread(target=uv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not uv.started:
        assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        uv.should_exit = True
        thread.join(20)
        sock.close()


@pytest.fixture(scope="module")
def base_url(server) -> Iterator[str]:
    with live_server(server) as url:
        yield url


class Gate:
    """Holds a generation inside the transformer's first forward pass until `open()` (a forward pre-hook on
    every module of the transformer): a slow generation on demand."""

    def __init__(self, pipe: MaskControlPipeline):
        self.entered = threading.Event()
        self.released = threading.Event()
        self.handles = [m.register_forward_pre_hook(self._hook) for m in pipe.transformer.modules()]

    def _hook(self, module, args) -> None:
        self.entered.set()
        assert self.released.wait(30), "the test never opened the gate"

    def open(self) -> None:
        self.released.set()

    def remove(self) -> None:
        self.open()
        for handle in self.handles:
            handle.remove()


@pytest.fixture
def gate(pipe) -> Iterator[Gate]:
    gate = Gate(pipe)
    yield gate
    gate.remove()


def wait_until(condition, timeout: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def raw_request(url: str, body: bytes, *, content_length: int | None = None) -> socket.socket:
    """A POST /generate sent on a plain socket (so the test can hang up on it)."""
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=10)
    length = len(body) if content_length is None else content_length
    head = (
        f"POST /generate HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {length}\r\n\r\n"
    )
    sock.sendall(head.encode() + body)
    return sock


def read_reply(sock: socket.socket) -> str:
    """One HTTP response read off a socket: its head and its Content-Length bytes of body."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"the connection closed after {data!r}"
        data += chunk
    head, body = data.split(b"\r\n\r\n", 1)
    lines = head.decode().lower().split("\r\n")
    length = int(next(line.split(":")[1] for line in lines if line.startswith("content-length")))
    while len(body) < length:
        chunk = sock.recv(65536)
        assert chunk, "the connection closed inside the body"
        body += chunk
    return (head + b"\r\n\r\n" + body).decode()


def counters(server: MotionServer) -> dict:
    return dict(server.info()["generations"])


def assert_one_line_error(response, status: int) -> str:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and isinstance(body["error"], str) and body["error"]
    assert "\n" not in body["error"] and "Traceback" not in body["error"]
    return body["error"]


# ----------------------------------------------------------------------------------------- endpoints


def test_health_info_and_openapi(client, server):
    assert client.get("/health").json() == {"status": "ok"}
    info = client.get("/info").json()
    assert info["joint_names"] == list(sk.JOINT_NAMES) and info["fps"] == sk.FPS
    assert info["schedules"] == ["fast", "accurate", "none"]  # "paper" only with allow_paper
    assert (
        info["limits"]["max_frames"] == limits.MAX_FRAMES
        and info["limits"]["max_targets"] == limits.MAX_TARGETS
    )
    assert info["text_encoder"] == "minilm" and info["control_branch"] is True
    for name in ("tokenizer", "transformer", "residual", "control_branch"):
        assert info["components"][name]["parameters"] > 0 and info["components"][name]["config"]
    assert {"json", "npz", "bvh"} <= set(info["formats"])
    assert set(info["generations"]) >= {"started", "finished", "aborted", "cancelled_in_queue", "rejected"}

    schema = client.get("/openapi.json").json()
    request = schema["components"]["schemas"]["GenerateRequest"]
    assert {"text", "length", "seed", "schedule", "control", "objective", "timeline", "formats"} <= set(
        request["properties"]
    )
    length = request["properties"]["length"]["anyOf"][0]
    assert (length["minimum"], length["maximum"]) == (limits.MIN_FRAMES, limits.MAX_FRAMES)
    response = schema["components"]["schemas"]["GenerateResponse"]
    assert {"global_positions", "local_rotations", "report", "files"} <= set(response["properties"])
    generate = schema["paths"]["/generate"]["post"]
    assert generate["requestBody"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "GenerateRequest"
    )
    assert {"200", "413", "422", "503"} <= set(generate["responses"])
    assert "InfoResponse" in json.dumps(schema["paths"]["/info"])
    assert client.get("/docs").status_code == 200


def test_generate_over_a_socket(base_url, server):
    before = counters(server)
    body = {
        "text": "a person walks forward and waves",
        "length": LENGTH,
        "seed": 3,
        "schedule": "none",
        "control": CONTROL,
        "formats": ["json", "bvh", "npz"],
        "bvh_fps": 30,
    }
    response = httpx.post(f"{base_url}/generate", json=body, timeout=60)
    assert response.status_code == 200, response.text
    out = response.json()
    assert out["frames"] == LENGTH and out["fps"] == sk.FPS
    assert out["joint_names"] == list(sk.JOINT_NAMES) and out["parents"] == list(sk.PARENTS)
    positions = np.array(out["global_positions"])
    quats = np.array(out["local_rotations"])
    root = np.array(out["root_translation"])
    assert positions.shape == (LENGTH, 22, 3) and quats.shape == (LENGTH, 22, 4) and root.shape == (LENGTH, 3)
    assert np.array(out["foot_contacts"]).shape == (LENGTH, 4)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-5)
    fk = forward_kinematics(
        torch.as_tensor(np.array(out["offsets"])),
        torch.as_tensor(root),
        quat_to_matrix(torch.as_tensor(quats)),
    )
    np.testing.assert_allclose(fk.numpy(), positions, atol=1e-4)  # the arrays are one consistent rig motion

    report = out["report"]
    errors = report["control_error"]
    assert errors["targets"] == 5 and set(errors["per_joint"]) == {"pelvis", "right_wrist"}
    assert errors["mean_cm"] >= 0 and "control_error_before_rig_solve" in report
    assert report["unmet_targets"]["threshold_cm"] == 2.0 and report["unmet_targets"]["count"] >= 0
    distance = np.linalg.norm(positions[47, 0] - np.array([0, 0.92, 1.4])) * 100
    assert errors["per_joint"]["pelvis"]["max_cm"] >= round(distance, 3) - 1e-3
    timings = report["timings"]
    assert 0 < timings["generation_s"] <= timings["total_s"]

    bvh = out["files"]["bvh"]
    assert bvh.startswith("HIERARCHY") and "Frame Time: 0.03333333" in bvh
    arrays = np.load(io.BytesIO(base64.b64decode(out["files"]["npz"])))
    np.testing.assert_allclose(arrays["global_positions"], positions, atol=1e-5)
    assert str(arrays["text"]) == "a person walks forward and waves"

    after = counters(server)
    assert after["started"] == before["started"] + 1 and after["finished"] == before["finished"] + 1


def test_timeline_and_no_finish(client):
    timeline = {
        "length": 48,
        "entries": [
            {"text": "a person walks forward", "part": "lower_body", "start": 0, "end": 48},
            {"text": "a person waves", "part": "right_arm", "start": 16, "end": 40},
        ],
    }
    response = client.post("/generate", json={"timeline": timeline, "schedule": "none", "formats": ["json"]})
    assert response.status_code == 200, response.text
    out = response.json()
    assert (
        out["frames"] == 48 and out["report"]["kind"] == "timeline" and out["report"]["timeline"]["entries"]
    )

    response = client.post("/generate", json={**QUICK, "finish": False, "formats": ["json", "bvh"]})
    assert response.status_code == 200, response.text
    out = response.json()
    assert out["report"]["rig_solve"] is False and out["local_rotations"] is None
    assert np.array(out["global_positions"]).shape == (40, 22, 3) and out["files"]["bvh"].startswith(
        "HIERARCHY"
    )


# -------------------------------------------------------------------------------------------- bad input


def _post_raw(client, content: bytes, content_type: str = "application/json"):
    return client.post("/generate", content=content, headers={"content-type": content_type})


@pytest.mark.parametrize(
    ("body", "status", "says"),
    [
        (b'{"text": "a person walks", "length": ', 400, "malformed JSON"),
        (b"", 400, "JSON object"),
        (b"[" * 20000 + b"]" * 20000, 400, "malformed JSON"),
        (b"[1, 2]", 422, "JSON object"),
        ({"text": "x", "length": 500}, 422, "length"),
        ({"text": "x", "length": "120"}, 422, "length"),
        ({"text": "x", "length": 39}, 422, "length"),
        ({"text": 5}, 422, "text"),
        ({"text": "x" * (limits.MAX_TEXT_CHARS + 1)}, 422, f"at most {limits.MAX_TEXT_CHARS}"),
        ({"length": 60}, 422, "text"),
        ({"text": "x", "seed": -1}, 422, "seed"),
        ({"text": "x", "schedule": "slow"}, 422, "schedule"),
        ({"text": "x", "schedule": "paper"}, 422, "--allow-paper"),
        ({"text": "x", "colour": "red"}, 422, "unknown field 'colour'"),
        ({"text": "x", "formats": ["fbx"]}, 422, "formats"),
        ({"text": "x", "bvh_units": "inch"}, 422, "bvh_units"),
        ({"text": "x", "finish": False, "formats": ["npz"]}, 422, "finish"),
        (
            {"text": "x", "control": {"targets": [{"joint": "nose", "frame": 3, "position": [0, 1, 0]}]}},
            422,
            "unknown joint",
        ),
        ({"text": "x", "control": {"length": 60, "targets": []}}, 422, "no targets"),
        (
            {
                "text": "x",
                "length": 60,
                "control": {"targets": [{"joint": 0, "frame": 70, "position": [0, 1, 0]}]},
            },
            422,
            "outside",
        ),
        (
            {"text": "x", "control": {"targets": [{"joint": "pelvis", "frame": 3, "position": [0, 40, 0]}]}},
            422,
            "centimetres",
        ),
        (
            {"text": "x", "objective": {"objectives": [{"type": "python", "function": "os:getcwd"}]}},
            422,
            "'python' objectives run user code",
        ),
        ({"text": "x", "objective": {"objectives": [{"type": "teleport"}]}}, 422, "unknown objective type"),
        ({"text": "x", "timeline": {"length": 60, "entries": []}}, 422, "leave out text"),
        (
            {
                "timeline": {
                    "length_seconds": 50,
                    "entries": [{"text": "a", "part": "whole_body", "start": 0, "end": 50}],
                }
            },
            422,
            "at most 30 s",
        ),
    ],
)
def test_bad_input_is_one_line_never_a_500(client, server, body, status, says):
    before = counters(server)["started"]
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    message = assert_one_line_error(_post_raw(client, content), status)
    assert says in message, message
    assert counters(server)["started"] == before  # refused before anything was queued


def test_body_must_be_sent_as_json(client):
    message = assert_one_line_error(_post_raw(client, b'{"text": "x"}', "text/plain"), 400)
    assert "Content-Type: application/json" in message  # a cross-site "simple" request is not parsed
    assert_one_line_error(client.get("/nowhere"), 404)
    assert_one_line_error(client.get("/generate"), 405)


def test_oversized_body_is_refused_before_it_is_read(client, base_url, server):
    big = json.dumps(
        {
            "text": "x",
            "control": {"length": 60, "targets": [{"joint": 0, "frame": 1, "position": [0, 1, 0]}] * 60000},
        }
    )
    assert len(big) > server.max_body_bytes
    message = assert_one_line_error(_post_raw(client, big.encode()), 413)
    assert "larger than" in message
    # Over a socket: the header alone says the body is too large, and 413 comes back without it being sent.
    sock = raw_request(base_url, b"", content_length=server.max_body_bytes + 1)
    with sock:
        reply = read_reply(sock)
    assert reply.startswith("HTTP/1.1 413") and '"error"' in reply


def test_loopback_host_names_only(server):
    guarded = TestClient(create_app(server, allowed_hosts=allowed_hosts_for("127.0.0.1")))  # no lifespan
    assert guarded.get("/health", headers={"host": "localhost:8000"}).status_code == 200
    assert guarded.get("/health", headers={"host": "127.0.0.1:8000"}).status_code == 200
    assert "not served here" in assert_one_line_error(
        guarded.get("/health", headers={"host": "attacker.example"}), 400
    )
    assert allowed_hosts_for("0.0.0.0") is None


# ---------------------------------------------------------------------------------------------- the queue


def test_concurrent_clients_are_all_answered(base_url, server):
    before = counters(server)
    results: list[int] = []

    def one(seed: int) -> None:
        response = httpx.post(f"{base_url}/generate", json={**QUICK, "seed": seed}, timeout=60)
        results.append(response.status_code)

    threads = [threading.Thread(target=one, args=(seed,)) for seed in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert not any(thread.is_alive() for thread in threads)
    assert results == [200] * 4
    assert counters(server)["finished"] == before["finished"] + 4


def test_full_queue_answers_503_at_once(pipe, gate):
    small = MotionServer(pipe, max_queue=1)
    try:
        with live_server(small) as url:
            statuses: dict[int, int] = {}

            def one(index: int) -> None:
                response = httpx.post(f"{url}/generate", json={**QUICK, "seed": index}, timeout=60)
                statuses[index] = response.status_code
                if response.status_code == 503:
                    assert "busy" in response.json()["error"]

            first = threading.Thread(target=one, args=(0,))
            first.start()
            assert gate.entered.wait(20)  # request 0 runs (held at the gate)
            others = [threading.Thread(target=one, args=(i,)) for i in (1, 2, 3)]
            for thread in others:
                thread.start()
            wait_until(lambda: len(statuses) == 2, what="two 503s while the generation is held")
            assert sorted(statuses.values()) == [503, 503]  # one waits (max_queue 1), two are refused at once
            gate.open()
            for thread in [first, *others]:
                thread.join(60)
            assert not any(thread.is_alive() for thread in [first, *others])  # none hangs
            assert sorted(statuses.values()) == [200, 200, 503, 503] and statuses[0] == 200
            assert small.counters["rejected"] == 2 and small.counters["finished"] == 2
    finally:
        small.close()


# ----------------------------------------------------------------------------------------- disconnects


def test_disconnect_while_queued_never_starts(base_url, server, gate):
    before = counters(server)
    result: dict[str, int] = {}
    first = threading.Thread(
        target=lambda: result.update(
            status=httpx.post(f"{base_url}/generate", json=QUICK, timeout=60).status_code
        )
    )
    first.start()
    assert gate.entered.wait(20)
    waiting = raw_request(base_url, json.dumps({**QUICK, "seed": 1}).encode())
    wait_until(lambda: server.queue_state()["waiting"] == 1, what="the second request to queue")
    waiting.close()  # the client hangs up while its request waits
    wait_until(lambda: server.queue_state()["waiting"] == 0, what="the queue to drop the request")
    gate.open()
    first.join(60)
    assert result["status"] == 200
    after = counters(server)
    assert after["cancelled_in_queue"] == before["cancelled_in_queue"] + 1
    assert after["started"] == before["started"] + 1  # the hung-up request never started
    assert after["finished"] == before["finished"] + 1


def test_disconnect_during_generation_aborts_it(base_url, server, gate):
    before = counters(server)
    running = raw_request(base_url, json.dumps({**QUICK, "length": 120}).encode())
    assert gate.entered.wait(20)
    running.close()  # the client hangs up during its generation
    wait_until(lambda: server.queue_state()["running_cancelled"], what="the server to see the disconnect")
    gate.open()  # the next forward pass raises GenerationCancelled
    wait_until(lambda: not server.queue_state()["running"], what="the generation to stop")
    after = counters(server)
    assert after["started"] == before["started"] + 1
    assert after["aborted"] == before["aborted"] + 1 and after["finished"] == before["finished"]
    # The pipeline is fine afterwards.
    response = httpx.post(f"{base_url}/generate", json=QUICK, timeout=60)
    assert response.status_code == 200 and response.json()["frames"] == 40


def test_stopping_answers_every_client(pipe, gate):
    stopping = MotionServer(pipe, max_queue=4)
    try:
        with live_server(stopping) as url:
            statuses: dict[int, tuple[int, str]] = {}

            def one(index: int) -> None:
                response = httpx.post(f"{url}/generate", json={**QUICK, "seed": index}, timeout=60)
                statuses[index] = (response.status_code, response.json()["error"])

            threads = [threading.Thread(target=one, args=(0,))]
            threads[0].start()
            assert gate.entered.wait(20)
            threads.append(threading.Thread(target=one, args=(1,)))
            threads[1].start()
            wait_until(lambda: stopping.queue_state()["waiting"] == 1, what="the second request to queue")
            stopping.stop(timeout=0.1)  # the waiting request is answered now, the running one is aborted
            gate.open()
            for thread in threads:
                thread.join(30)
            assert not any(thread.is_alive() for thread in threads)
            assert statuses == {
                0: (503, "the server is shutting down"),
                1: (503, "the server is shutting down"),
            }
            assert stopping.counters["aborted"] == 1 and stopping.counters["started"] == 1
    finally:
        stopping.close()


# ---------------------------------------------------------------------------------------------- the CLI


def test_cli_serve_options(monkeypatch):
    args = cli.build_parser().parse_args(["serve"])
    assert args.host == "127.0.0.1" and args.port == 8000 and args.max_queue == limits.DEFAULT_MAX_QUEUE
    assert args.handler is cli.cmd_serve
    seen = {}
    monkeypatch.setattr(server_module, "serve", lambda model, **options: seen.update(model=model, **options))
    assert cli.main(["serve", "--model", "m", "--port", "0", "--max-queue", "2", "--allow-paper"]) == 0
    assert seen == {
        "model": "m",
        "host": "127.0.0.1",
        "port": 0,
        "max_queue": 2,
        "allow_paper": True,
        "device": "cpu",
    }


def test_serve_refuses_bad_options_before_loading(capsys):
    assert cli.main(["serve", "--port", "70000"]) == 2
    assert cli.main(["serve", "--max-queue", "0", "--port", "0", "--model", "/nonexistent"]) == 2
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        assert cli.main(["serve", "--port", str(taken.getsockname()[1])]) == 2
    err = capsys.readouterr().err
    assert "port must be" in err and "max-queue" in err and "cannot listen" in err
