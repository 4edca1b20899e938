"""Load test of `maskcontrol app`: N concurrent generation requests through gradio_client, plus one bad one.

    .venv/bin/python scripts/app_load_test.py                    # a random tiny model, 16 requests
    .venv/bin/python scripts/app_load_test.py --model DIR --requests 8 --timeout 600

Starts the app on a free loopback port (127.0.0.1 only) in a subprocess, fires `--requests` generation
requests at once (each from its own gradio_client session, like separate users) and one request with a bad
control spec in the middle of them, then checks: every good request succeeds (they wait in the queue, one
generation at a time), each returns its video, top view and downloads, and the bad one fails with its one-line
message without disturbing the others. Reports per-request latency (queue wait included), the wall time and
the server's peak RSS (VmHWM; the process tree's peak sampled RSS too, ffmpeg included). Bounded: at most 32
requests, every request and the whole run time out. Exit code 0 when all checks pass.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor, wait
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAX_REQUESTS = 32
BAD_MESSAGE = "outside the motion"  # what the bad request's error must say


def tiny_model(folder: Path) -> Path:
    """A randomly initialised `tiny` model folder (all components) with the real clip's feature statistics."""
    import numpy as np
    import torch

    from maskcontrol.generation.pipeline import MaskControlPipeline
    from maskcontrol.models.config import preset
    from maskcontrol.models.control_branch import ControlBranch, ControlConfig
    from maskcontrol.models.tokenizer import MotionTokenizer
    from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
    from maskcontrol.motion.features import Normalizer

    torch.manual_seed(0)
    config = preset("tiny")
    normalizer = Normalizer.fit(np.load(ROOT / "examples" / "000612.npy")).with_feature_bias(5.0)
    transformer = MaskedTransformer(config.transformer)
    pipe = MaskControlPipeline(
        MotionTokenizer(config.tokenizer),
        transformer,
        ResidualTransformer(config.residual),
        normalizer,
        control_branch=ControlBranch(ControlConfig(transformer=config.transformer), base=transformer),
    )
    pipe.save_pretrained(folder)
    return folder


def say(message: str) -> None:
    sys.stdout.write(message + "\n")
    sys.stdout.flush()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tree_rss_kb(pid: int) -> int:
    """Resident memory (kB) of a process and its descendants, from /proc."""
    total, stack, seen = 0, [pid], set()
    while stack:
        p = stack.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            for task in Path(f"/proc/{p}/task").iterdir():
                stack += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return total


def peak_rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=None, help="model folder (default: a random tiny model)")
    parser.add_argument(
        "--requests", type=int, default=16, help=f"concurrent good requests (1..{MAX_REQUESTS})"
    )
    parser.add_argument("--length", type=int, default=60, help="frames per motion")
    parser.add_argument("--schedule", default="fast", choices=["fast", "none"])
    parser.add_argument("--timeout", type=float, default=900, help="seconds for the whole run")
    parser.add_argument("--out", default=None, help="also write the numbers as JSON here")
    args = parser.parse_args(argv)
    if not 1 <= args.requests <= MAX_REQUESTS:
        parser.error(f"--requests must be 1..{MAX_REQUESTS}")
    started_run = time.monotonic()
    work = Path(tempfile.mkdtemp(prefix="maskcontrol-load-"))
    model = Path(args.model) if args.model else tiny_model(work / "tiny_model")

    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    env = dict(os.environ, GRADIO_ANALYTICS_ENABLED="False", GRADIO_TEMP_DIR=str(work / "gradio"))
    log = open(work / "server.log", "w")
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "maskcontrol.apps.cli",
            "app",
            "--model",
            str(model),
            "--port",
            str(port),
            "--max-queue",
            str(args.requests + 8),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=work,
    )
    sampled_peak = 0
    stop = threading.Event()

    def sample() -> None:
        nonlocal sampled_peak
        while not stop.wait(0.2):
            sampled_peak = max(sampled_peak, tree_rss_kb(server.pid))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        deadline = time.monotonic() + min(300, args.timeout)
        while True:
            if server.poll() is not None:
                raise SystemExit(f"the app exited with {server.returncode}; see {work / 'server.log'}")
            try:
                with urllib.request.urlopen(url, timeout=5):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise SystemExit(f"the app did not start; see {work / 'server.log'}") from None
                time.sleep(0.5)
        startup_s = time.monotonic() - started_run
        idle_rss_kb = tree_rss_kb(server.pid)
        say(f"app up at {url} after {startup_s:.1f} s (model {model}); RSS {idle_rss_kb / 1024:.0f} MiB")

        from gradio_client import Client, handle_file

        bad_spec = work / "bad_control.json"
        bad_spec.write_text(
            json.dumps(
                {"length": 196, "targets": [{"joint": "pelvis", "frame": 190, "position": [0.0, 0.9, 3.0]}]}
            )
        )
        points = {
            "headers": ["joint", "x (m)", "z (m)", "height (m)", "frame"],
            "data": [
                ["pelvis", 0.0, 0.0, 0.92, ""],
                ["pelvis", 0.3, 1.0, 0.92, ""],
                ["pelvis", 0.8, 2.0, 0.92, ""],
            ],
        }

        # One client (session) per simulated user, connected before the burst: the burst is the generations.
        clients = [
            Client(
                url,
                verbose=False,
                analytics_enabled=False,
                download_files=str(work / f"client{i}"),
                httpx_kwargs={"timeout": 120},
            )
            for i in range(args.requests + 1)
        ]

        def request(i: int, bad: bool = False) -> dict:
            t0 = time.monotonic()
            client = clients[i]
            kwargs = dict(
                text=f"a person walks forward, take {i}",
                length=args.length,
                unit="frames",
                seed=i,
                schedule=args.schedule,
                preset="(none)",
                control_file=None,
                objective_file=None,
                timeline_file=None,
                points=points,
                mode="path",
                frame_mode="spread evenly",
            )
            if bad:
                kwargs["control_file"] = handle_file(str(bad_spec))
            job = client.submit(*kwargs.values(), api_name="/generate")
            try:
                video, top_view, errors, files, status = job.result(timeout=args.timeout)
            except Exception as error:  # noqa: BLE001 - the bad request's error is the point
                return {
                    "i": i,
                    "bad": bad,
                    "ok": False,
                    "error": " ".join(str(error).split())[:300],
                    "seconds": time.monotonic() - t0,
                }
            video_path = video.get("video") if isinstance(video, dict) else video
            names = sorted(Path(f).name for f in files or [])
            complete = bool(
                video_path
                and Path(video_path).is_file()
                and top_view
                and Path(top_view).is_file()
                and {"motion.bvh", "joints.npy", "report.json", "control.json"} <= set(names)
            )
            return {
                "i": i,
                "bad": bad,
                "ok": complete,
                "status": status,
                "files": names,
                "seconds": time.monotonic() - t0,
            }

        t0 = time.monotonic()
        remaining = args.timeout - (t0 - started_run)
        with ThreadPoolExecutor(args.requests + 1) as pool:
            futures = [pool.submit(request, i) for i in range(args.requests // 2)]
            futures.append(pool.submit(request, args.requests // 2, True))
            futures += [pool.submit(request, i) for i in range(args.requests // 2 + 1, args.requests + 1)]
            done, not_done = wait(futures, timeout=remaining)
        wall = time.monotonic() - t0
        results = [f.result() for f in done]
        good = [r for r in results if not r["bad"]]
        bad = [r for r in results if r["bad"]]
        latencies = sorted(r["seconds"] for r in good if r["ok"])
        peak_kb = peak_rss_kb(server.pid)
        summary = {
            "requests": args.requests,
            "succeeded": sum(r["ok"] for r in good),
            "timed_out": len(not_done),
            "bad_request_failed_cleanly": bool(bad) and not bad[0]["ok"] and BAD_MESSAGE in bad[0]["error"],
            "bad_request_error": bad[0].get("error") if bad else None,
            "wall_s": round(wall, 2),
            "startup_s": round(startup_s, 2),
            "latency_s": {
                "min": round(latencies[0], 2),
                "median": round(statistics.median(latencies), 2),
                "max": round(latencies[-1], 2),
            }
            if latencies
            else None,
            "per_request_s": round(wall / max(1, len(latencies)), 2),
            "server_peak_rss_mib": round(peak_kb / 1024, 1),
            "tree_peak_rss_mib": round(sampled_peak / 1024, 1),
            "idle_rss_mib": round(idle_rss_kb / 1024, 1),
            "length": args.length,
            "schedule": args.schedule,
        }
        failures = [r for r in good if not r["ok"]]
        for r in failures:
            say(f"request {r['i']} FAILED: {r.get('error') or r}")
        say(json.dumps(summary, indent=2))
        if args.out:
            Path(args.out).write_text(json.dumps({"summary": summary, "results": results}, indent=2) + "\n")
        ok = summary["succeeded"] == args.requests and not not_done and summary["bad_request_failed_cleanly"]
        say("PASS" if ok else "FAIL")
        return 0 if ok else 1
    finally:
        stop.set()
        server.terminate()
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


if __name__ == "__main__":
    sys.exit(main())
