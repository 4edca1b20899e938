"""Latency and throughput of `maskcontrol serve` on a controlled 196-frame request.

Starts the server (`python -m maskcontrol serve`, the bundled model unless --model) on a free loopback port,
sends one warm-up request, then measures
  * 1 client:  --requests requests one after another;
  * N clients: --clients threads at once, each sending --per-client requests;
and prints, per case, the client's latency (median, max), the server's generation time and total time from its
report, the overhead (latency - queue wait - generation, medians of per-request differences; goal <= 0.1 s;
"in the server": the report's total - queue wait - generation) and the throughput (requests / s,
against the 1 / generation time a busy server can reach at best: one generation at a time).

The request: examples/zigzag_wave.json's prompt and targets (pelvis zigzag + right-wrist wave) at length 196.

    python scripts/serve_bench.py --requests 3 --clients 8 --per-client 1
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def request_body(length: int, schedule: str) -> bytes:
    spec = json.loads((ROOT / "examples" / "zigzag_wave.json").read_text())
    control = {"targets": spec["targets"]}  # frames 0..159 lie inside the 196 frames
    body = {"text": spec["text"], "length": length, "schedule": schedule, "seed": 0, "control": control}
    return json.dumps(body).encode()


def post(url: str, body: bytes, timeout: float = 600.0) -> tuple[float, dict]:
    """(client latency in s, the response's report)."""
    request = urllib.request.Request(
        f"{url}/generate", data=body, headers={"Content-Type": "application/json"}, method="POST"
    )
    started = time.perf_counter()
    with urllib.request.urlopen(request, timeout=timeout) as response:
        payload = json.loads(response.read())
    return time.perf_counter() - started, payload["report"]


def wait_healthy(url: str, process: subprocess.Popen, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            sys.exit(f"the server exited with code {process.returncode}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.25)
    sys.exit("the server did not answer /health in time")


def summarise(name: str, results: list[tuple[float, dict]], wall: float) -> dict:
    latencies = [latency for latency, _ in results]
    generation = [report["timings"]["generation_s"] for _, report in results]
    queued = [report["timings"]["queue_s"] for _, report in results]
    server = [
        r["timings"]["total_s"] - r["timings"]["queue_s"] - r["timings"]["generation_s"] for _, r in results
    ]
    overhead = [latency - r["timings"]["queue_s"] - r["timings"]["generation_s"] for latency, r in results]
    return {
        "case": name,
        "requests": len(results),
        "latency_median_s": statistics.median(latencies),
        "latency_max_s": max(latencies),
        "generation_median_s": statistics.median(generation),
        "queue_median_s": statistics.median(queued),
        "server_overhead_median_s": statistics.median(server),
        "overhead_median_s": statistics.median(overhead),
        "overhead_max_s": max(overhead),
        "throughput_rps": len(results) / wall,
        "ideal_rps": 1.0 / statistics.mean(generation),
        "mean_error_cm": statistics.mean(report["control_error"]["mean_cm"] for _, report in results),
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| case | requests | latency median / max (s) | generation (s) | queue wait (s) "
        "| overhead median / max (s) | of which in the server (s) | throughput (req/s) "
        "| 1/generation (req/s) | mean error (cm) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['requests']} | {r['latency_median_s']:.3f} / {r['latency_max_s']:.3f} "
            f"| {r['generation_median_s']:.3f} | {r['queue_median_s']:.3f} "
            f"| {r['overhead_median_s']:.3f} / {r['overhead_max_s']:.3f} "
            f"| {r['server_overhead_median_s']:.3f} | {r['throughput_rps']:.3f} "
            f"| {r['ideal_rps']:.3f} | {r['mean_error_cm']:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default=None, help="model folder (default: the bundled model)")
    parser.add_argument("--requests", type=int, default=5, help="sequential requests of the 1-client case")
    parser.add_argument("--clients", type=int, default=8, help="concurrent clients of the second case")
    parser.add_argument("--per-client", type=int, default=1, help="requests each concurrent client sends")
    parser.add_argument("--length", type=int, default=196)
    parser.add_argument("--schedule", default="fast")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default=None, help="also write the rows as JSON here")
    args = parser.parse_args()

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    command = [sys.executable, "-m", "maskcontrol", "serve", "--port", str(port), "--device", args.device]
    command += ["--max-queue", str(max(32, args.clients * args.per_client))]
    if args.model:
        command += ["--model", args.model]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_healthy(url, process)
        body = request_body(args.length, args.schedule)
        post(url, body)  # warm-up: first-call allocations, caches

        results, started = [], time.perf_counter()
        for _ in range(args.requests):
            results.append(post(url, body))
        rows = [summarise("1 client", results, time.perf_counter() - started)]

        concurrent: list[tuple[float, dict]] = []
        failures: list[str] = []
        lock = threading.Lock()

        def client() -> None:
            for _ in range(args.per_client):
                try:
                    result = post(url, body)
                except Exception as error:  # a 503 or a timeout: reported, not fatal to the others
                    with lock:
                        failures.append(str(error))
                    continue
                with lock:
                    concurrent.append(result)

        threads = [threading.Thread(target=client) for _ in range(args.clients)]
        started = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        if concurrent:
            rows.append(summarise(f"{args.clients} clients", concurrent, time.perf_counter() - started))
        print(table(rows))
        print(
            f"\n{args.length} frames, schedule {args.schedule}, device {args.device}, "
            f"{os.cpu_count()} CPUs; overhead = client latency - queue wait - generation (per request)"
        )
        if failures:
            print(f"{len(failures)} concurrent requests failed, e.g. {failures[0]}")
        if args.out:
            Path(args.out).write_text(json.dumps(rows, indent=2) + "\n")
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()


if __name__ == "__main__":
    main()
