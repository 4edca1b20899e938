"""`maskcontrol serve`: a local HTTP JSON server that keeps one pipeline loaded and generates on request.

Endpoints (FastAPI; the OpenAPI page is at /docs, the schema at /openapi.json):
  GET  /health    {"status": "ok"}
  GET  /info      the model (component configs and parameter counts, text encoder), fps, joint names, the
                  schedules and formats offered, the per-request limits, the queue and generation counters
  POST /generate  a `GenerateRequest` JSON body -> a `GenerateResponse`: the rig motion as arrays, a report
                  (control errors, unmet targets, timings) and the files asked for (BVH text, base64 npz,
                  glb)

Requests are validated in full before they are queued (the web app's caps, `apps.web.limits`); bad input is
answered with 400 (not JSON) or 422 (JSON that does not validate), a body over the size cap with 413 before it
is read, every error as {"error": "<one line>"}, never a traceback.

One generation runs at a time, in a worker thread; at most `max_queue` requests wait behind it and a request
that finds the queue full gets 503 at once. A client that disconnects while its request waits is taken out of
the queue (its generation never starts); one that disconnects during its generation has it aborted at the
next forward pass of a model component (a forward pre-hook on every module raises `GenerationCancelled`), and
a result that finished before the abort took effect is dropped. /info counts all of these.

Security: the server binds 127.0.0.1 by default, answers only Host headers naming the loopback then (against
DNS rebinding), parses bodies as JSON only with a JSON Content-Type (a browser's cross-site "simple" request
is refused) and never runs Python objectives (`objective_from_spec(..., allow_python=False)`). There is no
authentication: listening on another address (`--host 0.0.0.0`) lets anyone who reaches it generate.
"""

from __future__ import annotations

import asyncio
import base64
import collections
import ipaddress
import json
import logging
import socket
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from pydantic_core import to_json
from starlette.exceptions import HTTPException as StarletteHTTPException

from maskcontrol.apps.folders import BvhOptions, model_label, motion_report
from maskcontrol.apps.web import limits
from maskcontrol.errors import InputError, one_line
from maskcontrol.generation.control import ControlSignal, check_reachable, control_from_spec
from maskcontrol.generation.objectives import Objective, objective_from_spec
from maskcontrol.generation.pipeline import MaskControlPipeline, MotionSample, validate_text
from maskcontrol.generation.timeline import TimelineSpec, generate_timeline, parse_timeline
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.bvh import format_bvh, resample_joints
from maskcontrol.motion.gltf import rig_glb_bytes
from maskcontrol.motion.rig import canonical_rig, rig_bvh_text, write_rig_npz

logger = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
SCHEDULES = (
    "fast",
    "accurate",
    "none",
)  # "paper" (~1,600 optimisation steps per motion) only with allow_paper
FORMATS = ("json", "npz", "bvh", "glb")
MAX_BODY_BYTES = limits.MAX_UPLOAD_BYTES  # a request body is at most what the web app takes as one upload
MAX_QUEUE_RANGE = (1, 1000)
DISCONNECT_POLL_S = 0.05  # how often a waiting request checks whether its client is still there
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
_RECEIVED = "maskcontrol.received"  # scope key: perf_counter() when the request arrived
_TOTAL_MARK = "@@total_s@@"  # replaced by the total time once the response text is made
MOTION_FIELDS = (
    "joint_names",
    "rig_joint_names",
    "parents",
    "offsets",
    "root_translation",
    "local_rotations",
    "global_positions",
    "foot_contacts",
)
DECIMALS = 6  # of the floats in the response arrays (micrometres, 1e-6 of a quaternion)


# ------------------------------------------------------------------------------------------------- models


class GenerateRequest(BaseModel):
    """The body of POST /generate: a prompt (optionally controlled) or a timeline."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "text": "a person walks forward and waves",
                    "length": 80,
                    "seed": 0,
                    "schedule": "fast",
                    "control": {"targets": [{"joint": "pelvis", "frame": 79, "position": [0.0, 0.92, 2.0]}]},
                    "formats": ["json", "bvh"],
                }
            ]
        },
    )

    text: str | None = Field(
        None,
        description="the prompt (required unless `timeline` is given)",
        json_schema_extra={"maxLength": limits.MAX_TEXT_CHARS},
    )
    length: int | None = Field(
        None,
        ge=limits.MIN_FRAMES,
        le=limits.MAX_FRAMES,
        description=f"frames at {sk.FPS} fps (default: the control's length, else {limits.DEFAULT_LENGTH})",
    )
    seed: int = Field(0, ge=0, le=limits.MAX_SEED)
    schedule: Literal["fast", "accurate", "none", "paper"] = Field(
        "fast",
        description="logits optimisation schedule; 'paper' only on a server started with --allow-paper",
    )
    control: dict[str, Any] | None = Field(
        None,
        description='a control spec as in the control .json files: {"length"?, "targets": [{"joint", '
        '"frame", "position": [x, y, z] (metres, Y up), "weight"?} or {"joint", "frames", "positions"}]}',
    )
    objective: dict[str, Any] | None = Field(
        None,
        description='an objective spec {"objectives": [{"type", "weight"?, ...}]} ("python" objectives are '
        "refused)",
    )
    timeline: dict[str, Any] | None = Field(
        None,
        description='a timeline spec {"length_seconds" | "length", "base_text"?, "entries": [{"text", '
        '"part", "start", "end"}]}; then no text, length, control or objective',
    )
    formats: list[Literal["json", "npz", "bvh", "glb"]] = Field(
        default_factory=lambda: ["json"],
        min_length=1,
        max_length=len(FORMATS),
        description="json: the motion's arrays in the response; bvh: BVH text; npz, glb: base64 files",
    )
    bvh_fps: float = Field(float(sk.FPS), ge=1, le=1000, allow_inf_nan=False, description="BVH frame rate")
    bvh_units: Literal["m", "cm"] = Field("m", description="BVH length unit")
    finish: bool = Field(
        True, description="run the rig solve (false: the decoder's joints, no npz / glb, an IK-fitted BVH)"
    )


class GenerationTimings(BaseModel):
    queue_s: float = Field(description="seconds the request waited for the generation before it")
    generation_s: float = Field(description="seconds of the pipeline call (or the timeline)")
    total_s: float = Field(description="seconds from the request's arrival to its response text")


class GenerationReport(BaseModel):
    model_config = ConfigDict(extra="allow")

    kind: Literal["generate", "timeline"]
    seed: int
    schedule: str
    finish: bool
    frames: int
    rig_solve: bool
    control_error: dict[str, Any] = Field(
        description="targets, mean_cm, max_cm, over_50cm and per_joint errors (empty without control)"
    )
    unmet_targets: dict[str, Any] | None = Field(
        None, description="targets missed by more than threshold_cm, the worst first (with control)"
    )
    timings: GenerationTimings


class GeneratedFiles(BaseModel):
    bvh: str | None = Field(None, description="BVH text")
    npz: str | None = Field(None, description="base64 of the npz (the arrays below, the prompt, the targets)")
    glb: str | None = Field(None, description="base64 of a binary glTF of the rig motion")


class GenerateResponse(BaseModel):
    """The rig motion (the arrays with "json" in formats), its report and the files asked for."""

    frames: int
    fps: float
    joint_names: list[str] | None = None
    rig_joint_names: list[str] | None = None
    parents: list[int] | None = None
    offsets: list[list[float]] | None = Field(None, description="(22, 3) rest offsets, metres")
    root_translation: list[list[float]] | None = Field(None, description="(T, 3) metres")
    local_rotations: list[list[list[float]]] | None = Field(None, description="(T, 22, 4) w, x, y, z")
    global_positions: list[list[list[float]]] | None = Field(
        None, description="(T, 22, 3) metres, Y up: forward kinematics of the above"
    )
    foot_contacts: list[list[bool]] | None = Field(
        None, description="(T, 4) left ankle, left foot, right ankle, right foot"
    )
    report: GenerationReport
    files: GeneratedFiles


class ErrorResponse(BaseModel):
    error: str = Field(description="what is wrong, on one line")


class ComponentInfo(BaseModel):
    type: str
    parameters: int
    config: dict[str, Any]


class LimitsInfo(BaseModel):
    min_frames: int
    max_frames: int
    default_length: int
    max_text_chars: int
    max_targets: int
    max_seed: int
    max_body_bytes: int
    max_timeline_seconds: float
    max_timeline_entries: int


class QueueInfo(BaseModel):
    max_queue: int = Field(description="requests that may wait behind the running one")
    waiting: int
    running: bool = Field(description="a generation is running")
    running_cancelled: bool = Field(
        description="its client has gone: it stops at the next forward pass of a model component"
    )


class GenerationCounters(BaseModel):
    started: int = Field(description="generations that started")
    finished: int = Field(description="... and finished")
    failed: int = Field(description="... and raised")
    aborted: int = Field(description="... and were aborted because their client disconnected")
    dropped: int = Field(description="finished results whose client had disconnected")
    cancelled_in_queue: int = Field(description="requests whose client disconnected before they started")
    rejected: int = Field(description="requests answered 503 because the queue was full")


class InfoResponse(BaseModel):
    model: str
    device: str
    text_encoder: str
    components: dict[str, ComponentInfo]
    control_branch: bool
    fps: float
    joint_names: list[str]
    parents: list[int]
    body_parts: list[str]
    schedules: list[str]
    formats: list[str]
    limits: LimitsInfo
    queue: QueueInfo
    generations: GenerationCounters


# -------------------------------------------------------------------------------------------------- jobs


class GenerationCancelled(Exception):
    """Raised inside a model forward pass once the running request's client has gone."""


class QueueFull(Exception):
    """The queue holds `max_queue` waiting requests already."""


@dataclass
class Plan:
    """A validated request: everything the worker and the encoder need."""

    kind: Literal["generate", "timeline"]
    seed: int
    schedule: str
    finish: bool
    formats: tuple[str, ...]
    bvh: BvhOptions
    text: str = ""
    length: int = 0
    signal: ControlSignal | None = None
    objective: Objective | None = None
    timeline: TimelineSpec | None = None


@dataclass
class Generated:
    """What the worker hands back: the motion and the report of its generation."""

    sample: MotionSample
    report: dict
    generation_s: float


@dataclass(eq=False)
class Job:
    plan: Plan
    loop: asyncio.AbstractEventLoop
    future: asyncio.Future
    cancelled: threading.Event = field(default_factory=threading.Event)
    state: Literal["waiting", "running", "done"] = "waiting"
    finished: bool = False  # the generation ran to its end
    queued_at: float = field(default_factory=time.perf_counter)
    started_at: float | None = None


def _resolve(future: asyncio.Future, outcome: tuple[str, Any]) -> None:
    if not future.done():
        future.set_result(outcome)


# ------------------------------------------------------------------------------------------------- server


class MotionServer:
    """One loaded pipeline, the request queue and its worker thread, validation and the response encoder.

    `create_app(server)` puts the HTTP endpoints in front of it. The pipeline gets a forward pre-hook on every
    module of its components (removed by `close`) that aborts the running generation once its client is gone.
    """

    def __init__(
        self,
        pipe: MaskControlPipeline,
        *,
        model_label: str = "",
        allow_paper: bool = False,
        max_queue: int = limits.DEFAULT_MAX_QUEUE,
        max_body_bytes: int = MAX_BODY_BYTES,
    ):
        check_max_queue(max_queue)
        self.pipe = pipe
        self.model_label = model_label
        self.allow_paper = bool(allow_paper)
        self.max_queue = max_queue
        self.max_body_bytes = int(max_body_bytes)
        self._cond = threading.Condition()
        self._waiting: collections.deque[Job] = collections.deque()
        self._running: Job | None = None
        self._stopping = False
        self._thread: threading.Thread | None = None
        self.counters = dict.fromkeys(GenerationCounters.model_fields, 0)
        self._hooks = [
            module.register_forward_pre_hook(self._check_cancelled)
            for component in self._components().values()
            for module in component.modules()
        ]

    def _components(self) -> dict[str, torch.nn.Module]:
        pipe = self.pipe
        named = {
            "tokenizer": pipe.tokenizer,
            "transformer": pipe.transformer,
            "residual": pipe.residual,
            "control_branch": pipe.control_branch,
        }
        return {name: module for name, module in named.items() if module is not None}

    @property
    def schedules(self) -> tuple[str, ...]:
        return SCHEDULES + (("paper",) if self.allow_paper else ())

    # ------------------------------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the worker thread (once)."""
        with self._cond:
            self._stopping = False  # a worker still finishing an abort after `stop` carries on
            if self._thread is not None and self._thread.is_alive():
                return
            self._thread = threading.Thread(target=self._work, name="maskcontrol-generation", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Cancel the waiting requests, abort the running one and end the worker thread."""
        with self._cond:
            self._stopping = True
            waiting, self._waiting = list(self._waiting), collections.deque()
            for job in waiting:
                job.state = "done"
                job.cancelled.set()
            if self._running is not None:
                self._running.cancelled.set()
            self._cond.notify_all()
            thread = self._thread
        for job in waiting:
            self._hand_back(job, ("cancelled", None))
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def close(self) -> None:
        """`stop`, and take the cancellation hooks off the pipeline's modules."""
        self.stop()
        for hook in self._hooks:
            hook.remove()
        self._hooks = []

    # ---------------------------------------------------------------------------------------------- queue

    def submit(self, plan: Plan, loop: asyncio.AbstractEventLoop) -> Job:
        """Queue a validated request; QueueFull when `max_queue` requests wait already."""
        self.start()
        with self._cond:
            if len(self._waiting) >= self.max_queue:
                self.counters["rejected"] += 1
                raise QueueFull(
                    f"the server is busy: {len(self._waiting)} requests are waiting "
                    f"(at most {self.max_queue}); try again later"
                )
            job = Job(plan, loop, loop.create_future())
            self._waiting.append(job)
            self._cond.notify()
        return job

    def cancel(self, job: Job) -> None:
        """The client of `job` has gone: take it out of the queue (it never starts), abort its generation at
        the next forward pass, or count its finished result as dropped."""
        with self._cond:
            if job.cancelled.is_set():
                return
            job.cancelled.set()
            if job.state == "waiting":
                self._waiting.remove(job)
                job.state = "done"
                self.counters["cancelled_in_queue"] += 1
                logger.info("a client disconnected while its request waited: it will not run")
            elif job.state == "done" and job.finished:
                self.counters["dropped"] += 1
                logger.info("a client disconnected before its result was sent: dropped")

    def queue_state(self) -> dict:
        with self._cond:
            running = self._running
            return {
                "max_queue": self.max_queue,
                "waiting": len(self._waiting),
                "running": running is not None,
                "running_cancelled": running is not None and running.cancelled.is_set(),
            }

    def _check_cancelled(self, module, args) -> None:  # a forward pre-hook: returns None to change nothing
        job = self._running
        if job is not None and job.cancelled.is_set() and threading.current_thread() is self._thread:
            raise GenerationCancelled(f"aborted before a forward pass of {type(module).__name__}")

    @staticmethod
    def _hand_back(job: Job, outcome: tuple[str, Any]) -> None:
        try:
            job.loop.call_soon_threadsafe(_resolve, job.future, outcome)
        except RuntimeError:  # the event loop has closed: nobody waits for this job any more
            pass

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._waiting and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
                job = self._waiting.popleft()
                if job.cancelled.is_set():  # cancel() removes such jobs; kept for safety
                    self.counters["cancelled_in_queue"] += 1
                    continue
                job.state, job.started_at = "running", time.perf_counter()
                self._running = job
                self.counters["started"] += 1
            try:
                outcome: tuple[str, Any] = ("ok", self._generate(job.plan))
                counter = "finished"
            except GenerationCancelled:
                outcome, counter = ("cancelled", None), "aborted"
                logger.info("a client disconnected during its generation: aborted")
            except InputError as error:
                outcome, counter = ("input_error", error), "failed"
            except Exception as error:  # reported as a 500 without details; the log has the traceback
                logger.exception("generation failed")
                outcome, counter = ("error", error), "failed"
            with self._cond:
                self._running = None
                job.state, job.finished = "done", counter == "finished"
                self.counters[counter] += 1
                if job.finished and job.cancelled.is_set():  # it ended before the hook saw the cancel
                    self.counters["dropped"] += 1
            self._hand_back(job, outcome)

    # ----------------------------------------------------------------------------------------- validation

    def plan(self, request: GenerateRequest) -> Plan:
        """Validate a request in full (InputError, one line)."""
        if request.schedule not in self.schedules:
            raise InputError(
                f"schedule {request.schedule!r} is not offered here (start the server with --allow-paper); "
                f"use one of {', '.join(self.schedules)}"
            )
        formats = tuple(dict.fromkeys(request.formats))
        if not request.finish and {"npz", "glb"} & set(formats):
            raise InputError("npz and glb hold the rig motion: they need finish: true")
        common = {
            "seed": request.seed,
            "schedule": request.schedule,
            "finish": request.finish,
            "formats": formats,
            "bvh": BvhOptions(float(request.bvh_fps), request.bvh_units),
        }
        if request.timeline is not None:
            given = [
                name
                for name in ("text", "length", "control", "objective")
                if getattr(request, name) is not None
            ]
            if given:
                raise InputError(
                    f"a timeline carries its own prompts and length: leave out {', '.join(given)}"
                )
            spec = _prefixed("timeline", parse_timeline, request.timeline)
            if spec.length > limits.MAX_TIMELINE_SECONDS * sk.FPS:
                raise InputError(
                    f"timelines here are at most {limits.MAX_TIMELINE_SECONDS:g} s, "
                    f"got {spec.length / sk.FPS:g} s"
                )
            if len(spec.entries) > limits.MAX_TIMELINE_ENTRIES:
                raise InputError(
                    f"timelines here have at most {limits.MAX_TIMELINE_ENTRIES} entries, "
                    f"got {len(spec.entries)}"
                )
            return Plan("timeline", timeline=spec, length=spec.length, **common)
        if request.text is None or not request.text.strip():
            raise InputError("text must be a non-empty prompt (or give a timeline)")
        text = validate_text(limits.check_text(request.text), "text")
        signal = None
        if request.control is not None:
            control_length = request.length
            if control_length is None and "length" not in request.control:
                control_length = limits.DEFAULT_LENGTH
            signal = _prefixed("control", control_from_spec, request.control, length=control_length)
            if signal.num_targets == 0:
                raise InputError("control: the spec has no targets")
            limits.check_target_count(signal)
        length = (
            request.length
            if request.length is not None
            else (signal.length if signal is not None else limits.DEFAULT_LENGTH)
        )
        length = sk.validate_length(length)
        if signal is not None and request.finish:
            check_reachable(signal, canonical_rig())
        objective = None
        if request.objective is not None:
            objective = _prefixed(
                "objective", objective_from_spec, request.objective, length=length, allow_python=False
            )
        return Plan("generate", text=text, length=length, signal=signal, objective=objective, **common)

    # ----------------------------------------------------------------------------------------- generation

    def _generate(self, plan: Plan) -> Generated:
        started = time.perf_counter()
        report: dict[str, Any] = {
            "kind": plan.kind,
            "seed": plan.seed,
            "schedule": plan.schedule,
            "finish": plan.finish,
            "model": self.model_label,
        }
        if plan.timeline is not None:
            spec = plan.timeline
            result = generate_timeline(
                self.pipe, spec, seed=plan.seed, schedule=plan.schedule, finish=plan.finish
            )
            title = " | ".join(f"{e.part}: {e.text}" for e in spec.entries)[:120]
            sample = result.sample(title)
            report.update(length=spec.length, timeline=result.report())
        else:
            out = self.pipe(
                [plan.text],
                [plan.length],
                control=plan.signal,
                objective=plan.objective,
                schedule=plan.schedule,
                finish=plan.finish,
                seed=plan.seed,
            )
            sample = out.sample(0)
            report.update(
                text=plan.text,
                length=out.lengths[0],
                control_branch=self.pipe.control_branch is not None,
                targets=0 if plan.signal is None else plan.signal.num_targets,
            )
        return Generated(sample, report, time.perf_counter() - started)

    def encode(self, job: Job, generated: Generated, received: float) -> bytes:
        """The response JSON of a finished generation (runs in a thread, off the event loop)."""
        plan, sample = job.plan, generated.sample
        rig_motion = sample.rig_motion
        if rig_motion is not None:
            joints = rig_motion.joints()  # (T, 22, 3): exactly what the BVH and the npz give
        else:
            joints = np.asarray(sample.joints, dtype=np.float64)
        report: dict[str, Any] = {
            **generated.report,
            **motion_report(joints, sample, plan.signal, plan.objective),
        }
        payload: dict[str, Any] = {"frames": len(joints), "fps": float(sk.FPS)}
        payload.update(
            dict.fromkeys(MOTION_FIELDS)
        )  # null unless "json" is asked for (and the rig solve ran)
        if "json" in plan.formats:
            payload.update(
                joint_names=list(sk.JOINT_NAMES),
                parents=list(sk.PARENTS),
                global_positions=_array(joints),
            )
            if rig_motion is not None:
                payload.update(
                    rig_joint_names=list(rig_motion.rig.names),
                    offsets=_array(rig_motion.rig.offsets),
                    root_translation=_array(rig_motion.root),
                    local_rotations=_array(rig_motion.quaternions()),
                    foot_contacts=np.asarray(sample.contacts, dtype=bool).tolist(),
                )
        payload["report"] = report  # its timings come last
        payload["files"] = self._files(plan, sample, joints)
        started_at = job.started_at if job.started_at is not None else job.queued_at
        report["timings"] = {
            "queue_s": round(started_at - job.queued_at, 4),
            "generation_s": round(generated.generation_s, 4),
            "total_s": _TOTAL_MARK,
        }
        text = to_json(payload, inf_nan_mode="null", fallback=_plain)
        total = time.perf_counter() - received
        return text.replace(to_json(_TOTAL_MARK), f"{total:.4f}".encode(), 1)

    @staticmethod
    def _files(plan: Plan, sample: MotionSample, joints: np.ndarray) -> dict[str, str]:
        files: dict[str, str] = {}
        rig_motion = sample.rig_motion
        bvh = plan.bvh
        if "bvh" in plan.formats:
            if rig_motion is not None:
                files["bvh"] = rig_bvh_text(
                    rig_motion, fps=bvh.fps, units=bvh.units, rotation_order=bvh.rotation_order
                )
            else:
                resampled = resample_joints(joints, sk.FPS, bvh.fps)
                files["bvh"] = format_bvh(
                    resampled, bvh.fps, units=bvh.units, rotation_order=bvh.rotation_order
                )
        if "npz" in plan.formats and rig_motion is not None:
            extra = {"text": np.array(sample.text)}
            if plan.signal is not None:
                extra["targets"] = plan.signal.as_dense(len(joints)).astype(np.float32)
            with tempfile.TemporaryDirectory(prefix="maskcontrol-serve-") as folder:
                path = Path(folder) / "motion.npz"
                write_rig_npz(path, rig_motion, contacts=sample.contacts, extra=extra)
                files["npz"] = base64.b64encode(path.read_bytes()).decode("ascii")
        if "glb" in plan.formats and rig_motion is not None:
            files["glb"] = base64.b64encode(rig_glb_bytes(rig_motion)).decode("ascii")
        return files

    # ----------------------------------------------------------------------------------------------- info

    def info(self) -> dict:
        components = {
            name: {
                "type": type(module).__name__,
                "parameters": int(sum(p.numel() for p in module.parameters())),
                "config": json.loads(to_json(module.config.to_dict(), fallback=_plain))
                if hasattr(module, "config")
                else {},
            }
            for name, module in self._components().items()
        }
        with self._cond:
            counters = dict(self.counters)
        formats = list(FORMATS)
        return {
            "model": self.model_label,
            "device": str(self.pipe.device),
            "text_encoder": str(self.pipe.text_encoder_spec),
            "components": components,
            "control_branch": self.pipe.control_branch is not None,
            "fps": float(sk.FPS),
            "joint_names": list(sk.JOINT_NAMES),
            "parents": list(sk.PARENTS),
            "body_parts": list(sk.BODY_PARTS),
            "schedules": list(self.schedules),
            "formats": formats,
            "limits": {
                "min_frames": limits.MIN_FRAMES,
                "max_frames": limits.MAX_FRAMES,
                "default_length": limits.DEFAULT_LENGTH,
                "max_text_chars": limits.MAX_TEXT_CHARS,
                "max_targets": limits.MAX_TARGETS,
                "max_seed": limits.MAX_SEED,
                "max_body_bytes": self.max_body_bytes,
                "max_timeline_seconds": limits.MAX_TIMELINE_SECONDS,
                "max_timeline_entries": limits.MAX_TIMELINE_ENTRIES,
            },
            "queue": self.queue_state(),
            "generations": counters,
        }


def check_max_queue(max_queue: int) -> None:
    low, high = MAX_QUEUE_RANGE
    if isinstance(max_queue, bool) or not isinstance(max_queue, int) or not low <= max_queue <= high:
        raise InputError(f"max-queue must be an integer in {low}..{high}")


def _prefixed(what: str, parse: Callable[..., Any], *args, **kwargs) -> Any:
    """`parse(*args, **kwargs)` with its InputError prefixed by `what` (the request field)."""
    try:
        return parse(*args, **kwargs)
    except InputError as error:
        raise InputError(f"{what}: {error}") from None


def _array(values: np.ndarray) -> list:
    """An array as nested lists of floats rounded to DECIMALS (the JSON writes non-finite values as null)."""
    return np.round(np.asarray(values, dtype=np.float64), DECIMALS).tolist()


def _plain(value: Any) -> Any:
    """What the JSON writer cannot write itself (numpy scalars and arrays in a report) as Python values."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return str(value)


# ------------------------------------------------------------------------------------------------ the app


def _error(status: int, message: object, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": one_line(message, 300) or "error"}, status_code=status, headers=headers)


def _short(value: Any) -> str:
    return one_line(repr(value), 60)


def validation_message(errors: list[dict]) -> tuple[int, str]:
    """(status, one line) of a request that failed FastAPI's parsing or the request model."""
    first = errors[0] if errors else {}
    kind = first.get("type", "")
    loc = [str(part) for part in first.get("loc", ())]
    if loc[:1] == ["body"]:
        loc = loc[1:]
    if kind == "json_invalid":
        position = f" at character {loc[0]}" if loc else ""
        return 400, f"malformed JSON: {first.get('ctx', {}).get('error', 'cannot parse the body')}{position}"
    if not loc:
        if kind == "missing":
            return 400, "the request needs a JSON object as its body (Content-Type: application/json)"
        if isinstance(first.get("input"), bytes | str):
            return 400, "the body must be JSON sent with the header Content-Type: application/json"
        return 422, "the body must be a JSON object"
    name = ".".join(loc)
    if kind == "extra_forbidden":
        known = ", ".join(GenerateRequest.model_fields)
        message = f"unknown field {name!r}; the fields are {known}"
    elif kind == "missing":
        message = f"{name} is required"
    else:
        message = f"{name}: {first.get('msg', 'invalid value')}"
        if "input" in first and not isinstance(first["input"], dict | list):
            message += f", got {_short(first['input'])}"
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    return 422, message


def allowed_hosts_for(host: str) -> tuple[str, ...] | None:
    """The Host header names a server bound to `host` answers: loopback names for a loopback address
    (against DNS rebinding), any (None) otherwise."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    return tuple(dict.fromkeys((*LOOPBACK_NAMES, host))) if loopback else None


class _RequestGuard:
    """ASGI middleware: stamps the arrival time, refuses Host headers outside `allowed_hosts` and bodies over
    `max_body_bytes` (413, by the Content-Length header before anything is read, else as it streams in), and
    hands the app the body it has read in full."""

    def __init__(self, app, *, max_body_bytes: int, allowed_hosts: tuple[str, ...] | None) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.allowed_hosts = allowed_hosts

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        scope[_RECEIVED] = time.perf_counter()
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        if self.allowed_hosts is not None:
            name = _host_name(headers.get("host", ""))
            if name not in self.allowed_hosts:
                await _send_error(send, 400, f"host {name[:60]!r} is not served here (loopback only)")
                return
        cap = self.max_body_bytes
        too_large = f"the request body is larger than {cap} bytes ({cap / 2**20:.1f} MB)"
        declared = headers.get("content-length")
        if declared is not None and declared.strip().isdigit() and int(declared) > self.max_body_bytes:
            await _send_error(send, 413, too_large)
            return
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return  # the client left before its body arrived: nothing to answer
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await _send_error(send, 413, too_large)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body, replayed = b"".join(chunks), False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: the disconnect, when the client goes

        await self.app(scope, replay, send)


def _host_name(host: str) -> str:
    host = host.strip().lower()
    if host.startswith("["):  # [::1]:8000
        return host[1:].split("]", 1)[0]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


async def _send_error(send, status: int, message: str) -> None:
    body = to_json({"error": one_line(message, 300)})
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})


async def _wait_for(job: Job, request: Request) -> tuple[str, Any] | None:
    """The job's outcome, or None once the client has disconnected (the job then cancelled)."""
    while True:
        done, _ = await asyncio.wait({job.future}, timeout=DISCONNECT_POLL_S)
        if done:
            return job.future.result()
        if await request.is_disconnected():
            return None


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorResponse, "description": "not JSON, or a Host header outside the loopback"},
    413: {"model": ErrorResponse, "description": "the body is larger than the limit"},
    422: {"model": ErrorResponse, "description": "JSON that does not validate (types, limits, specs)"},
    503: {"model": ErrorResponse, "description": "the queue is full"},
}


def create_app(server: MotionServer, *, allowed_hosts: tuple[str, ...] | None = None) -> FastAPI:
    """The FastAPI app in front of `server` (its worker runs while the app's lifespan does, or from the
    first request). `allowed_hosts`: Host header names it answers (None: any)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        server.start()
        yield
        server.stop()

    app = FastAPI(
        title="maskcontrol server",
        summary="Text-to-motion generation with joint control, objectives and body-part timelines.",
        version=_version(),
        lifespan=lifespan,
    )
    app.state.server = server
    app.add_middleware(_RequestGuard, max_body_bytes=server.max_body_bytes, allowed_hosts=allowed_hosts)

    @app.exception_handler(RequestValidationError)
    async def on_validation_error(request: Request, error: RequestValidationError) -> JSONResponse:
        status, message = validation_message(list(error.errors()))
        return _error(status, message)

    @app.exception_handler(StarletteHTTPException)
    async def on_http_error(request: Request, error: StarletteHTTPException) -> JSONResponse:
        detail = error.detail
        if error.status_code == 400 and detail == "There was an error parsing the body":
            detail = "malformed JSON: the body cannot be parsed (nested too deeply, or a number too long?)"
        return _error(error.status_code, detail, getattr(error, "headers", None))

    @app.exception_handler(InputError)
    async def on_input_error(request: Request, error: InputError) -> JSONResponse:
        return _error(422, error)

    @app.exception_handler(QueueFull)
    async def on_queue_full(request: Request, error: QueueFull) -> JSONResponse:
        return _error(503, error, {"Retry-After": "1"})

    @app.exception_handler(Exception)
    async def on_unexpected(request: Request, error: Exception) -> JSONResponse:
        logger.error("unexpected error on %s %s: %s", request.method, request.url.path, one_line(error, 200))
        return _error(500, "internal server error (the server's log says more)")

    @app.get("/health", summary="liveness")
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get(
        "/info", response_model=InfoResponse, summary="the model, the limits, the queue and its counters"
    )
    async def info() -> dict:
        return server.info()

    @app.post(
        "/generate",
        response_model=GenerateResponse,
        responses=ERROR_RESPONSES,
        summary="generate one motion (a prompt, optionally controlled, or a timeline)",
    )
    async def generate(body: GenerateRequest, request: Request) -> Response:
        received = request.scope.get(_RECEIVED, time.perf_counter())
        plan = await asyncio.to_thread(server.plan, body)  # a large control spec takes a while to check
        job = server.submit(plan, asyncio.get_running_loop())
        outcome = None
        try:
            outcome = await _wait_for(job, request)
        finally:
            if outcome is None:  # the client went, or this handler was cancelled (shutdown)
                server.cancel(job)
        if outcome is None:
            return _error(499, "the client disconnected")
        status, value = outcome
        if status == "cancelled":  # the server stopped before or during this generation
            return _error(503, "the server is shutting down")
        if status == "input_error":
            return _error(422, value)
        if status == "error":
            return _error(500, "generation failed (the server's log says more)")
        if await request.is_disconnected():  # the result is dropped (counted by cancel)
            server.cancel(job)
            return _error(499, "the client disconnected")
        content = await asyncio.to_thread(server.encode, job, value, received)
        if await request.is_disconnected():
            server.cancel(job)
            return _error(499, "the client disconnected")
        return Response(content, media_type="application/json")

    return app


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("maskcontrol")
    except Exception:  # not installed as a distribution (a source checkout on sys.path)
        return "0"


# ---------------------------------------------------------------------------------------------- serving


def load_server(
    model_dir: str | Path | None = None,
    *,
    allow_paper: bool = False,
    max_queue: int = limits.DEFAULT_MAX_QUEUE,
    device: str = "cpu",
) -> MotionServer:
    """Load the model (the bundled one by default) and its text encoder into a MotionServer."""
    check_max_queue(max_queue)
    started = time.perf_counter()
    pipe = MaskControlPipeline.from_pretrained(model_dir, device=device)
    pipe.text_encoder  # noqa: B018 - load the text encoder now, not on the first request
    logger.info("loaded model %s in %.1f s", model_label(model_dir), time.perf_counter() - started)
    return MotionServer(
        pipe, model_label=model_label(model_dir), allow_paper=allow_paper, max_queue=max_queue
    )


def check_address(host: str, port: int) -> None:
    """InputError unless `host`:`port` can be listened on now (a taken port, an address not on this
    machine), said on one line before the model is loaded."""
    if not isinstance(host, str) or not host.strip():
        raise InputError("host must be an address such as 127.0.0.1 or 0.0.0.0")
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError("port must be an integer in 0..65535")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as error:
        raise InputError(f"cannot listen on {host}: {one_line(error.strerror or error)}") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as error:
            raise InputError(f"cannot listen on {host}:{port}: {one_line(error.strerror or error)}") from None


def serve(
    model_dir: str | Path | None = None,
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    max_queue: int = limits.DEFAULT_MAX_QUEUE,
    allow_paper: bool = False,
    device: str = "cpu",
) -> None:
    """Load the model and serve the API with uvicorn until interrupted."""
    import uvicorn

    check_max_queue(max_queue)
    check_address(host, port)
    server = load_server(model_dir, allow_paper=allow_paper, max_queue=max_queue, device=device)
    hosts = allowed_hosts_for(host)
    if hosts is None:
        logger.warning(
            "listening on %s: anyone who can reach this machine on port %d can generate (no authentication)",
            host,
            port,
        )
    app = create_app(server, allowed_hosts=hosts)
    config = uvicorn.Config(app, host=host, port=port, log_level="info", timeout_graceful_shutdown=10)
    try:
        uvicorn.Server(config).run()
    finally:
        server.close()


__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "FORMATS",
    "SCHEDULES",
    "GenerateRequest",
    "GenerateResponse",
    "InfoResponse",
    "MotionServer",
    "allowed_hosts_for",
    "check_address",
    "create_app",
    "load_server",
    "serve",
]
