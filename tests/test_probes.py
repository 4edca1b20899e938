"""The text-following probes' checks pass on the synthesizer's own clips of each action and fail on the wrong
ones (the checks measure what the prompt asks, not something every motion does)."""

import math

import numpy as np
import pytest

from maskcontrol.data.synth import writer
from maskcontrol.data.synth.programs import Action, Program, Segment, Style
from maskcontrol.eval.probes import PROBES, run_probes

# The synthesizer's program of each probe's action (what its captions would describe).
ACTIONS = {
    "walk forward": Action("walk", {"speed": 1.2}),
    "walk backward": Action("walk_backward", {"speed": 0.8}),
    "jog": Action("jog", {"speed": 2.5}),
    "run": Action("run", {"speed": 4.0}),
    "sidestep left": Action("sidestep", {"side": 1.0, "speed": 0.5}),
    "sidestep right": Action("sidestep", {"side": -1.0, "speed": 0.5}),
    "turn left": Action("turn_in_place", {"angle": math.pi / 2}),
    "turn right": Action("turn_in_place", {"angle": -math.pi / 2}),
    "turn around": Action("turn_in_place", {"angle": math.pi}),
    "stand still": Action("stand"),
    "jump": Action("jump", {"count": 1, "height": 0.3}),
    "jump forward": Action("jump", {"count": 1, "height": 0.3, "distance": 0.6}),
    "hop": Action("hop", {"side": "left", "count": 3}),
    "sit down": Action("sit", {"mode": "down"}),
    "squat": Action("squat", {"count": 1}),
    "crouch": Action("crouch", {"stay_down": True}),
    "bend over": Action("bend"),
    "wave right": Action("wave", {"hand": "right"}),
    "wave left": Action("wave", {"hand": "left"}),
    "raise right arm": Action("raise", {"hand": "right"}),
    "raise both arms": Action("raise", {"hand": "both"}),
    "kick": Action("kick", {"side": "right", "height": 0.6}),
    "punch": Action("punch", {"hand": "right", "count": 2}),
    "clap": Action("clap", {"count": 3}),
}
BY_NAME = {p.name: p for p in PROBES}


def clip_of(action: Action, frames: int = 120, seed: int = 0) -> np.ndarray:
    style = Style.sample(np.random.default_rng(seed))
    return writer.synthesize_clip(seed, 0, Program((Segment(action, frames),), style)).joints


def test_there_are_at_least_20_probes_and_each_has_an_action():
    assert len(PROBES) >= 20 and set(BY_NAME) == set(ACTIONS)


@pytest.mark.parametrize("name", sorted(ACTIONS))
def test_each_check_passes_on_its_own_action(name):
    passed, measured = BY_NAME[name].check(clip_of(ACTIONS[name]))
    assert passed, f"{name}: {measured}"


@pytest.mark.parametrize(
    ("name", "other"),
    [
        ("walk forward", "walk backward"),
        ("walk backward", "walk forward"),
        ("sidestep left", "sidestep right"),
        ("turn left", "turn right"),
        ("jump", "stand still"),
        ("sit down", "wave right"),
        ("wave right", "wave left"),
        ("raise right arm", "raise both arms"),
        ("kick", "punch"),
        ("clap", "stand still"),
        ("run", "walk forward"),
        ("stand still", "walk forward"),
    ],
)
def test_checks_fail_on_another_action(name, other):
    passed, measured = BY_NAME[name].check(clip_of(ACTIONS[other]))
    assert not passed, f"{name} passed on {other}: {measured}"


class _ReplayPipeline:
    """Answers each prompt with the synthesized clip of its probe's action."""

    def __call__(self, texts, lengths, *, seed=None, **options):
        from types import SimpleNamespace

        by_text = {p.text: p.name for p in PROBES}
        motions = [clip_of(ACTIONS[by_text[t]], n, seed or 0) for t, n in zip(texts, lengths, strict=True)]
        return SimpleNamespace(motion=lambda i: motions[i])


def test_run_probes_reports_every_probe_and_seed():
    results = run_probes(_ReplayPipeline(), seeds=(0, 1))
    assert len(results) == 2 * len(PROBES)
    assert sum(r.passed for r in results) / len(results) >= 0.9
