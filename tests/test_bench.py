"""`maskcontrol bench` end to end on a tiny model (structure and sanity, never speed), its pieces, and the
batched L-BFGS of the final latent that the default "fast" schedule uses."""

import json
import math

import numpy as np
import pytest
import torch

from maskcontrol.apps.cli import main
from maskcontrol.eval import bench
from maskcontrol.generation import generate as generation
from maskcontrol.generation import schedule as schedules
from maskcontrol.generation.generate import decode_latent
from maskcontrol.generation.logits_optimization import optimize_latent
from maskcontrol.generation.schedule import LatentOptimization, LogitsOptimization, OptimizationSchedule
from maskcontrol.generation.targets import ControlTensors, joint_target_loss, max_target_error
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import features_to_joints

# A paper-like schedule small enough for a unit test (the real one runs ~1600 decoder passes per motion).
SMALL_PAPER = OptimizationSchedule(LogitsOptimization((0, 0, 2)), LatentOptimization(6))
ADAM = LatentOptimization(40)
LBFGS = LatentOptimization(40, "lbfgs")


@pytest.fixture
def tiny_data(tmp_path, real_features):
    """A HumanML3D-layout folder with two test clips cut from the real example clip."""
    root = tmp_path / "data"
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    clips = {"a": real_features[:120], "b": real_features[60:199]}
    for name, features in clips.items():
        np.save(root / "new_joint_vecs" / f"{name}.npy", features.astype(np.float32))
        (root / "texts" / f"{name}.txt").write_text(f"a person walks {name}#a/DET person/NOUN#0.0#0.0\n")
    (root / "test.txt").write_text("a\nb\n")
    np.save(root / "Mean.npy", real_features.mean(0))
    np.save(root / "Std.npy", real_features.std(0) + 1e-3)
    return root


def _finite_positive(value) -> bool:
    return isinstance(value, float | int) and math.isfinite(value) and value > 0


def test_bench_cli_writes_json_and_markdown(tmp_path, tiny_model_dir, tiny_data, monkeypatch, capsys):
    monkeypatch.setitem(schedules.SCHEDULES, "paper", SMALL_PAPER)
    out, md = tmp_path / "bench.json", tmp_path / "bench.md"
    code = main(
        [
            "bench",
            "--model",
            str(tiny_model_dir),
            "--data",
            str(tiny_data),
            "--samples",
            "2",
            "--length",
            "64",
            "--cases",
            "sparse_pelvis",
            "--schedules",
            "paper,fast",
            "--batch-sizes",
            "1,2",
            "--paper-batch-scale",
            "0.5",
            "--threads",
            "1",
            "--out",
            str(out),
            "--markdown",
            str(md),
        ]
    )
    assert code == 0
    result = json.loads(out.read_text())
    assert {
        "format",
        "machine",
        "model",
        "data",
        "settings",
        "schedules",
        "cases",
        "uncontrolled",
        "results",
        "vs_paper",
        "summary",
        "notes",
    } <= set(result)
    assert result["data"]["samples"] == 2 and result["data"]["lengths"] == [64]
    assert result["cases"]["sparse_pelvis"]["joints"] == ["pelvis"]
    assert 1 <= result["cases"]["sparse_pelvis"]["targets_per_sample"] <= 5
    assert result["model"]["random_weights"] is False
    for key in ("batch_1", "batch_2"):
        assert _finite_positive(result["uncontrolled"][key]["seconds_per_motion"])
    runs = result["results"]["sparse_pelvis"]
    assert set(runs) == {"paper", "fast"}
    for name in ("paper", "fast"):
        for key in ("batch_1", "batch_2"):
            run = runs[name][key]
            assert _finite_positive(run["seconds_per_motion"]) and run["cpu_seconds_per_motion"] >= 0
            assert run["peak_mb"] is None or math.isfinite(run["peak_mb"])
            share = run["breakdown"]["share"]
            assert set(share) == {"transformer", "decoder", "kinematics", "rig_solve", "other"}
            assert all(0 <= v <= 1 + 1e-6 for v in share.values()) and sum(share.values()) <= 1 + 1e-6
            assert run["breakdown"]["seconds_per_motion"]["transformer"] > 0
            assert run["breakdown"]["seconds_per_motion"]["rig_solve"] > 0  # the rig solve runs by default
    # Batch 1 of a guided schedule: errors measured, the decoder ran forward and backward.
    for name in ("paper", "fast"):
        errors = runs[name]["batch_1"]["errors"]
        assert errors["finite"] and math.isfinite(errors["avg_err_cm"]) and errors["avg_err_cm"] >= 0
        assert 0 <= errors["over_50cm_pct"] <= 100 and 0 <= errors["over_20cm_pct"] <= 100
        assert errors["targets"] == 2 * result["cases"]["sparse_pelvis"]["targets_per_sample"]
        breakdown = runs[name]["batch_1"]["breakdown"]
        assert breakdown["decoder_calls_backward"] > 0
        assert breakdown["seconds_per_motion"]["decoder_backward"] > 0
    assert "extrapolated" in runs["paper"]["batch_2"] and "errors" not in runs["paper"]["batch_2"]
    assert "errors" in runs["fast"]["batch_2"]
    assert _finite_positive(result["vs_paper"]["sparse_pelvis"]["fast"]["speedup_batch_1"])
    assert "min_speedup_batch_1" in result["summary"]
    table = md.read_text()
    assert "| sparse_pelvis | fast |" in table and "| uncontrolled |" in table
    assert "rig solve included" in table and result["settings"]["finish"] is True
    assert "| sparse_pelvis | fast |" in capsys.readouterr().out


def test_bench_random_preset_with_synthesized_targets_of_clip_lengths():
    result = bench.bench(
        preset_name="tiny",
        samples=2,
        length=None,
        cases="dense_pelvis",
        schedules="fast",
        batch_sizes="1,2",
        progress=None,
    )
    lengths = result["data"]["sample_lengths"]
    assert result["model"]["random_weights"] and "meaningless" in " ".join(result["notes"])
    assert all(n % sk.UNIT_LENGTH == 0 and sk.MIN_FRAMES <= n <= sk.MAX_FRAMES for n in lengths)
    for key in ("batch_1", "batch_2"):  # dense pelvis: one target per frame of every sample
        errors = result["results"]["dense_pelvis"]["fast"][key]["errors"]
        assert errors["finite"] and errors["targets"] == sum(lengths)


def test_case_masks():
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        sparse = bench.case_mask(bench.CASES["sparse_pelvis"], 60, 64, g)
        assert 1 <= sparse[:, sk.PELVIS].sum() <= 5 and sparse.sum() == sparse[:, sk.PELVIS].sum()
        assert not sparse[60:].any()
    dense = bench.case_mask(bench.CASES["dense_pelvis"], 60, 64, g)
    assert dense[:60, sk.PELVIS].all() and dense.sum() == 60
    multi = bench.case_mask(bench.CASES["multi_joint"], 60, 60, g)
    frames = multi.any(-1)
    assert frames.sum() == 15
    for joint in sk.STANDARD_CONTROL_JOINTS:
        assert torch.equal(multi[:, joint], frames)


def test_bad_bench_arguments_are_input_errors(tiny_model_dir, capsys):
    assert main(["bench", "--model", str(tiny_model_dir), "--cases", "cartwheel"]) == 2
    assert "unknown bench case" in capsys.readouterr().err
    assert main(["bench", "--model", str(tiny_model_dir), "--schedules", "slow"]) == 2
    assert main(["bench", "--model", str(tiny_model_dir), "--length", "50"]) == 2


def test_instrumentation_times_components_and_restores_them(tiny_pipeline):
    models = tiny_pipeline.models
    original = generation.features_to_joints
    lengths = torch.tensor([48])
    latent = torch.randn(1, 12, models.tokenizer.config.code_dim, requires_grad=True)
    with bench.instrument(models, torch.device("cpu")) as clock:
        joints = decode_latent(models, latent, lengths)[1]
        joints.sum().backward()
    assert clock.calls["decoder_forward"] == 1 and clock.calls["decoder_backward"] == 1
    assert clock.calls["kinematics_forward"] == 1 and clock.calls["kinematics_backward"] == 1
    assert generation.features_to_joints is original and "forward" not in vars(models.tokenizer.decoder)
    # The instrumented decode computes exactly what the plain one does.
    assert torch.equal(joints.detach(), decode_latent(models, latent, lengths)[1].detach())
    assert latent.grad is not None and latent.grad.abs().sum() > 0


# ---------------------------------------------------------------------------------------------- L-BFGS


def _targets(real_features, batch: int) -> torch.Tensor:
    """Reachable targets (batch, 48, 22, 3): 48-frame windows of the real clip, as the decoder places them."""
    return torch.stack(
        [
            features_to_joints(torch.as_tensor(real_features[s : s + 48], dtype=torch.float32))
            for s in range(0, 40 * batch, 40)
        ]
    )


def _latent_problem(tiny_pipeline, real_features, batch: int = 1, density: float = 0.25):
    models = tiny_pipeline.models
    lengths = torch.full((batch,), 48)
    targets = _targets(real_features, batch)
    g = torch.Generator().manual_seed(1)
    mask = torch.rand(batch, 48, 22, generator=g) < density
    control = ControlTensors(targets, mask, torch.ones(batch, 48, 22))

    def decode(latent):
        return decode_latent(models, latent, lengths)[1]

    def loss(joints):
        return joint_target_loss(joints, control)

    def error(joints):
        return max_target_error(joints, control)

    latent = torch.zeros(batch, 12, models.tokenizer.config.code_dim)
    return decode, loss, error, latent


def test_lbfgs_beats_adam_at_equal_cost(tiny_pipeline, real_features):
    decode, loss, error, latent = _latent_problem(tiny_pipeline, real_features)
    after_adam = loss(decode(optimize_latent(latent, decode, loss, ADAM)))
    after_lbfgs = loss(decode(optimize_latent(latent, decode, loss, LBFGS)))
    assert after_lbfgs < 0.5 * after_adam
    assert after_lbfgs < 0.01 * loss(decode(latent))


def test_lbfgs_counts_evaluations_and_stops_within_tolerance(tiny_pipeline, real_features):
    decode, loss, error, latent = _latent_problem(tiny_pipeline, real_features)
    calls = []

    def counted(z):
        calls.append(1)
        return decode(z)

    result = optimize_latent(
        latent, counted, loss, LatentOptimization(200, "lbfgs"), tolerance=0.3, error_fn=error
    )
    assert float(error(decode(result))) <= 0.3
    assert len(calls) < 200  # stopped early
    calls.clear()
    optimize_latent(latent, counted, loss, LatentOptimization(7, "lbfgs"))
    assert len(calls) <= 7


def test_lbfgs_leaves_a_finished_sample_unchanged(tiny_pipeline, real_features):
    decode, loss, error, latent = _latent_problem(tiny_pipeline, real_features, batch=2)
    latent = torch.randn(latent.shape, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():  # sample 0's targets are its own decoded joints: already within tolerance
        start = decode(latent)
    control = ControlTensors(
        torch.cat([start[:1], _targets(real_features, 1)]),
        torch.ones(2, 48, 22, dtype=torch.bool),
        torch.ones(2, 48, 22),
    )

    def loss2(joints):
        return joint_target_loss(joints, control)

    def error2(joints):
        return max_target_error(joints, control)

    result = optimize_latent(
        latent, decode, loss2, LatentOptimization(20, "lbfgs"), tolerance=0.01, error_fn=error2
    )
    assert torch.equal(result[0], latent[0])
    assert loss2(decode(result))[1] < 0.5 * loss2(start)[1]


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_samples_are_independent(tiny_pipeline, real_features, optimizer):
    """Each sample has its own history and step: a batch gives (nearly) what each sample gives alone."""
    stage = LatentOptimization(15, optimizer)
    decode2, loss2, error2, latent2 = _latent_problem(tiny_pipeline, real_features, batch=2)
    batched = loss2(decode2(optimize_latent(latent2, decode2, loss2, stage)))
    decode1, loss1, _, latent1 = _latent_problem(tiny_pipeline, real_features, batch=1)
    alone = loss1(decode1(optimize_latent(latent1, decode1, loss1, stage)))
    assert torch.allclose(batched[0], alone[0], rtol=0.05, atol=1e-6)


def test_schedule_rejects_unknown_optimizer_and_round_trips():
    with pytest.raises(ValueError, match="latent optimizer"):
        LatentOptimization(10, "sgd")
    with pytest.raises(ValueError, match="non-negative"):
        LogitsOptimization((10, -1))
    for schedule in schedules.SCHEDULES.values():
        assert OptimizationSchedule.from_dict(schedule.to_dict()) == schedule


def test_an_objective_gets_the_latent_stages_objective_budget(tiny_pipeline, monkeypatch):
    stage = LatentOptimization(20, "lbfgs", objective_iterations=30)
    assert stage.for_guidance(has_objective=True).iterations == 30
    assert stage.for_guidance(has_objective=False) == stage
    assert LatentOptimization(20).for_guidance(has_objective=True).iterations == 20  # None: the same budget
    with pytest.raises(ValueError, match="non-negative"):
        LatentOptimization(20, objective_iterations=-1)
    budgets = []
    optimize = generation.optimize_latent
    monkeypatch.setattr(
        generation,
        "optimize_latent",
        lambda latent, decode, loss, stage, **kw: (
            budgets.append(stage.iterations) or optimize(latent, decode, loss, stage, **kw)
        ),
    )
    schedule = OptimizationSchedule(latent=LatentOptimization(2, "lbfgs", objective_iterations=3))
    cond = torch.zeros(1, tiny_pipeline.transformer.config.cond_dim)
    lengths = torch.tensor([16])
    height = lambda joints, lengths: joints[..., sk.HEAD, 1].mean(-1)  # noqa: E731
    generation.generate_motion(tiny_pipeline.models, cond, lengths, objective=height, schedule=schedule)
    targets = torch.zeros(1, 16, 22, 3)
    mask = torch.zeros(1, 16, 22, dtype=torch.bool)
    mask[0, 5, sk.PELVIS] = True
    control = ControlTensors(targets, mask, mask.float())
    generation.generate_motion(tiny_pipeline.models, cond, lengths, control=control, schedule=schedule)
    assert budgets == [3, 2]


def test_an_extrapolated_time_is_never_below_the_measured_run(monkeypatch):
    """On a loaded machine the run at 0 iterations can take longer than the run at the scale: the
    extrapolation then keeps the measured run's time (the full schedule contains it), not a negative one."""

    def measured(seconds):
        split = {k: seconds / len(bench.COMPONENTS) for k in bench.COMPONENTS}
        return {
            "seconds_per_motion": seconds,
            "seconds_per_call": [seconds],
            "cpu_seconds_per_motion": seconds,
            "breakdown": {"seconds_per_motion": split},
        }

    calls = iter([measured(1.0), measured(0.8)])  # at 0 iterations, then at the scale
    monkeypatch.setattr(bench, "_measure", lambda *args, **kwargs: next(calls))
    out = bench._extrapolated(None, [], SMALL_PAPER, 0.5, torch.device("cpu"), 3, None)
    assert out["seconds_per_motion"] == 0.8 and out["cpu_seconds_per_motion"] == 0.8
    calls = iter([measured(0.2), measured(0.5)])  # the usual case: a line through the two
    out = bench._extrapolated(None, [], SMALL_PAPER, 0.5, torch.device("cpu"), 3, None)
    effective = bench._iterations(bench.scaled_schedule(SMALL_PAPER, 0.5), 3) / bench._iterations(
        SMALL_PAPER, 3
    )
    assert (
        out["seconds_per_motion"] == pytest.approx(0.2 + 0.3 / effective) and out["seconds_per_motion"] > 0.5
    )
