"""The evaluation loop: protocols, the real row, oracle generators, the tiny model end to end, the CLI."""

import json
import shutil
import zlib
from dataclasses import replace

import numpy as np
import pytest
import torch

from maskcontrol.apps.cli import main
from maskcontrol.errors import InputError
from maskcontrol.eval.evaluator import Evaluator, EvaluatorConfig
from maskcontrol.eval.generators import GeneratedBatch, ground_truth_generator
from maskcontrol.eval.loop import evaluate
from maskcontrol.eval.protocols import PROTOCOLS, get_protocol, validate_density
from maskcontrol.eval.word_vectors import WordVectorizer
from maskcontrol.models.checkpoint import save_component
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import Normalizer

LENGTHS = (48, 64, 80, 100, 120, 150, 60, 72, 88, 96, 140, 180)


class HashVectorizer(WordVectorizer):
    """Deterministic 8-d word vectors (no files), for a tiny evaluator."""

    dim = 8

    def vector(self, word):
        return np.random.default_rng(zlib.crc32(word.encode())).standard_normal(self.dim).astype(np.float32)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory, real_features):
    """A 12-clip HumanML3D-layout test split cut from the real clip 000612."""
    root = tmp_path_factory.mktemp("eval_data")
    (root / "new_joint_vecs").mkdir()
    (root / "texts").mkdir()
    verbs = ("walk", "run", "jump", "turn", "wave", "kick")
    names = []
    for i, length in enumerate(LENGTHS):
        start = (i * 7) % (len(real_features) - length + 1)
        name = f"{i:06d}"
        np.save(root / "new_joint_vecs" / f"{name}.npy", real_features[start : start + length])
        verb = verbs[i % len(verbs)]
        (root / "texts" / f"{name}.txt").write_text(
            f"a person {verb}s#a/DET person/NOUN {verb}/VERB#0.0#0.0\n"
            f"someone {verb}s forward#someone/PRON {verb}/VERB forward/ADV#0.0#0.0\n"
        )
        names.append(name)
    (root / "test.txt").write_text("\n".join(names) + "\n")
    normalizer = Normalizer.fit(real_features)
    np.save(root / "Mean.npy", normalizer.mean)
    np.save(root / "Std.npy", normalizer.std)
    return root


def _tiny_evaluator(dataset_dir, word_dim=8):
    torch.manual_seed(0)
    evaluator = Evaluator(EvaluatorConfig.tiny(word_dim=word_dim))
    evaluator.set_normalizer(Normalizer(np.load(dataset_dir / "Mean.npy"), np.load(dataset_dir / "Std.npy")))
    return evaluator.eval()


@pytest.fixture(scope="module")
def tiny_evaluator(dataset_dir):
    return _tiny_evaluator(dataset_dir)


def _run(protocol, dataset_dir, evaluator=None, **kw):
    kw.setdefault("progress", False)
    return evaluate(
        None,
        protocol,
        dataset_dir,
        evaluator=evaluator,
        vectorizer=HashVectorizer() if evaluator is not None else None,
        **kw,
    )


# ------------------------------------------------------------------------------------------------- protocols


def test_registry_covers_every_protocol():
    required = {
        "t2m",
        "pelvis",
        "left_foot",
        "right_foot",
        "head",
        "left_wrist",
        "right_wrist",
        "random",
        "all",
        "cross",
        "all22",
        "tab5",
        "upper_body_edit",
        "hsi_head_height",
        "hsi_barrier",
        "hsi_square",
    }
    assert required <= set(PROTOCOLS)
    assert not PROTOCOLS["t2m"].controlled
    assert PROTOCOLS["pelvis"].joints == (sk.PELVIS,) and PROTOCOLS["pelvis"].density == "mixed"
    for name in ("left_foot", "right_foot", "head", "left_wrist", "right_wrist"):
        assert PROTOCOLS[name].joints == (sk.joint_id(name),) and PROTOCOLS[name].selection == "fixed"
    random = PROTOCOLS["random"]
    assert random.selection == "one_of" and random.joints == sk.STANDARD_CONTROL_JOINTS
    assert PROTOCOLS["all"].selection == "fixed" and PROTOCOLS["all"].joints == sk.STANDARD_CONTROL_JOINTS
    assert PROTOCOLS["cross"].selection == "cross"
    assert len(PROTOCOLS["all22"].joints) == sk.NUM_JOINTS
    tab5 = {v.name: v for v in PROTOCOLS["tab5"].variants}
    assert list(tab5) == ["No Control", "w/o Logits Regularizer", "w/o Logits Optimization", "Full model"]
    assert not tab5["No Control"].control
    no_regularizer, no_optimization = tab5["w/o Logits Regularizer"], tab5["w/o Logits Optimization"]
    assert not no_regularizer.use_control_branch and no_regularizer.schedule is None
    assert no_optimization.use_control_branch and no_optimization.schedule == "none"
    edit = PROTOCOLS["upper_body_edit"]
    assert edit.joints == (sk.PELVIS, sk.LEFT_FOOT, sk.RIGHT_FOOT) and edit.density == "all"
    assert edit.table == "tab3"
    assert {PROTOCOLS[f"hsi_{t}"].hsi_task for t in ("head_height", "barrier", "square")} == {
        "head_height",
        "barrier",
        "square",
    }
    assert all(PROTOCOLS[f"hsi_{t}"].table == "tab4" for t in ("head_height", "barrier", "square"))


def test_bad_protocol_and_density_names_raise_input_error(dataset_dir):
    with pytest.raises(InputError, match="unknown protocol"):
        get_protocol("pelvis_only")
    for bad in ("foo", "0", "150%", "7%", ""):
        with pytest.raises(InputError, match="density"):
            validate_density(bad)
    assert [validate_density(d) for d in ("1", "2", "5", "25%", "all", "mixed", "-1", "100%")] == [
        "1",
        "2",
        "5",
        "25%",
        "all",
        "mixed",
        "mixed",
        "all",
    ]
    with pytest.raises(InputError, match="density"):
        _run("pelvis", dataset_dir, density="half", generator=ground_truth_generator)
    with pytest.raises(InputError, match="joint-control"):
        _run("t2m", dataset_dir, density="5", generator=ground_truth_generator)
    with pytest.raises(InputError, match="repeats"):
        _run("pelvis", dataset_dir, repeats=0, generator=ground_truth_generator)


# ------------------------------------------------------------------------------------------ oracle generators


def test_real_row_has_zero_control_error_and_zero_fid(dataset_dir, tiny_evaluator):
    result = _run("all", dataset_dir, tiny_evaluator, repeats=2, generator=ground_truth_generator)
    assert [r.name for r in result.rows] == ["Real", "MaskControl"]
    real, oracle = result.row("Real"), result.row("MaskControl")
    for metric in ("traj_fail_50cm", "loc_fail_50cm", "avg_err", "traj_fail_20cm", "loc_fail_20cm"):
        assert real.values[metric] == [0.0, 0.0]
    assert all(abs(v) < 1e-3 for v in real.values["fid"]) and all(abs(v) < 1e-3 for v in oracle.values["fid"])
    # The oracle went through the same metric code: every number equals the real row's.
    for metric, values in real.values.items():
        assert np.allclose(values, oracle.values[metric], atol=1e-3), metric
    assert set(real.values) >= {
        "r_precision_top1",
        "r_precision_top2",
        "r_precision_top3",
        "matching_score",
        "diversity",
        "foot_skating",
        "max_acceleration",
    }


def test_offset_stub_gives_the_offset_as_average_error(dataset_dir):
    def shifted(offset):
        def generate(request):
            joints = request.reference_joints + np.asarray(offset, np.float32)
            return GeneratedBatch(request.reference_features, joints)

        return generate

    small = _run("random", dataset_dir, repeats=2, generator=shifted([0.03, 0.0, 0.04]))
    row = small.row("MaskControl")
    assert np.allclose(row.values["avg_err"], 0.05, atol=1e-6)
    assert row.values["traj_fail_50cm"] == [0.0, 0.0] and row.values["loc_fail_20cm"] == [0.0, 0.0]
    mean, half = row.summary()["avg_err"]
    assert mean == pytest.approx(0.05, abs=1e-6) and half == pytest.approx(0.0, abs=1e-6)
    assert "| 5.00 ± 0.00 |" in small.to_markdown()  # Avg err in cm
    large = _run("all22", dataset_dir, repeats=1, generator=shifted([0.0, 0.6, 0.0]))
    row = large.row("MaskControl")
    assert row.values["avg_err"] == [pytest.approx(0.6, abs=1e-6)]
    assert row.values["traj_fail_50cm"] == [1.0] and row.values["loc_fail_50cm"] == [1.0]


def _recording(records):
    def generate(request):
        records.append(request)
        return GeneratedBatch(request.reference_features, request.reference_joints)

    return generate


def test_joint_selections_and_densities(dataset_dir):
    standard = set(sk.STANDARD_CONTROL_JOINTS)
    seen = []
    _run("cross", dataset_dir, repeats=3, batch_size=4, generator=_recording(seen))
    combos = set()
    for request in seen:
        joints = {tuple(c.controlled_joints()) for c in request.control}
        assert len(joints) == 1 and set(next(iter(joints))) <= standard  # one combination per batch
        combos |= joints
    assert len(combos) > 1
    seen.clear()
    _run("random", dataset_dir, repeats=1, generator=_recording(seen))
    assert all(
        len(c.controlled_joints()) == 1 and c.controlled_joints()[0] in standard
        for r in seen
        for c in r.control
    )
    for density, count in (
        ("1", lambda n: 1),
        ("2", lambda n: 2),
        ("5", lambda n: 5),
        ("25%", lambda n: n // 4),
        ("all", lambda n: n),
    ):
        seen.clear()
        _run("all", dataset_dir, repeats=1, density=density, generator=_recording(seen))
        for request in seen:
            for i, (control, n) in enumerate(zip(request.control, request.lengths, strict=True)):
                assert control.controlled_joints() == sorted(standard)
                frames = control.mask.any(-1)
                assert frames.sum() == count(n) and (control.mask[frames][:, list(standard)]).all()
                gt = request.reference_joints[i, :n]
                assert np.array_equal(control.targets[control.mask], gt[control.mask])
    seen.clear()
    _run("upper_body_edit", dataset_dir, repeats=1, generator=_recording(seen))
    assert all(
        c.controlled_joints() == [sk.PELVIS, sk.LEFT_FOOT, sk.RIGHT_FOOT] and c.mask.any(-1).all()
        for r in seen
        for c in r.control
    )


def test_tab5_variants_get_their_switches(dataset_dir):
    seen = []
    result = _run("tab5", dataset_dir, repeats=1, limit=5, schedule="fast", generator=_recording(seen))
    assert [r.name for r in result.rows] == [
        "Real",
        "No Control",
        "w/o Logits Regularizer",
        "w/o Logits Optimization",
        "Full model",
    ]
    switches = [(r.control is not None, r.use_control_branch, r.schedule) for r in seen]
    assert switches == [
        (False, True, "fast"),
        (True, False, "fast"),
        (True, True, "none"),
        (True, True, "fast"),
    ]
    assert len({r.seed for r in seen}) == 1  # the variants are paired: same data, masks and seed
    assert "No Control" in result.to_markdown()


def test_seeds_make_runs_reproducible(dataset_dir):
    first, again, other = [], [], []
    _run("pelvis", dataset_dir, repeats=2, seed=3, generator=_recording(first))
    _run("pelvis", dataset_dir, repeats=2, seed=3, generator=_recording(again))
    _run("pelvis", dataset_dir, repeats=2, seed=4, generator=_recording(other))
    masks = lambda rs: [c.mask for r in rs for c in r.control]  # noqa: E731
    assert all(np.array_equal(a, b) for a, b in zip(masks(first), masks(again), strict=True))
    assert [r.seed for r in first] == [r.seed for r in again] != [r.seed for r in other]
    assert len({r.seed for r in first}) == len(first)  # one seed per (repeat, batch)


def test_head_height_objective_uses_gt_heights(dataset_dir, tiny_evaluator):
    losses = []

    def generate(request):
        if request.objective is not None:
            joints = torch.as_tensor(request.reference_joints)
            losses.append(request.objective(joints, torch.tensor(request.lengths)))
        return GeneratedBatch(request.reference_features, request.reference_joints)

    result = _run("hsi_head_height", dataset_dir, tiny_evaluator, generator=generate)
    assert [r.name for r in result.rows] == ["Real", "Unconstrained", "MaskControl"]
    assert losses and all(float(loss.abs().max()) < 1e-10 for loss in losses)
    for row in result.rows:
        assert row.values["constraint_error"] == [0.0] and row.values["unsuccessful_rate"] == [0.0]
    header = result.to_markdown().splitlines()[4]
    assert header == (
        "| Method | Foot skate ↓ | Max acc ↓ | Constraint err ↓ | Unsuccessful ↓ | FID ↓ | "
        "Diversity → | R-prec top-3 ↑ | s / motion |"
    )


# ------------------------------------------------------------------------------------------- the tiny model


def test_loop_on_the_tiny_model(tiny_pipeline, dataset_dir, tiny_evaluator, tmp_path):
    result = evaluate(
        tiny_pipeline,
        "pelvis",
        dataset_dir,
        repeats=2,
        limit=4,
        schedule="none",
        evaluator=tiny_evaluator,
        vectorizer=HashVectorizer(),
        progress=False,
    )
    assert result.settings["samples"] == 4 and result.repeats == 2
    for row in result.rows:
        summary = row.summary()
        assert set(summary) >= {
            "fid",
            "r_precision_top3",
            "diversity",
            "foot_skating",
            "avg_err",
            "traj_fail_50cm",
            "loc_fail_50cm",
            "traj_fail_20cm",
            "max_acceleration",
        }
        assert all(len(v) == 2 for v in row.values.values())
        assert all(len(pair) == 2 for pair in summary.values())  # (mean, 95% CI)
    assert result.row("MaskControl").mean("avg_err") > 0
    lines = result.to_markdown().splitlines()
    assert lines[4] == (
        "| Method | Joint | R-prec top-3 ↑ | FID ↓ | Diversity → | Foot skating ↓ | "
        "Traj err (50cm) % ↓ | Loc err (50cm) % ↓ | Avg err (cm) ↓ | Bone len dev (cm) ↓ | s / motion |"
    )
    assert lines[6].startswith("| Real | - | ") and lines[7].startswith("| MaskControl | Pelvis | ")
    assert " ± " in lines[7]
    data = json.loads(result.to_json(tmp_path / "r.json").read_text())
    assert {"protocol", "rows", "settings", "seeds", "timings", "machine", "units"} <= set(data)
    assert data["rows"][1]["metrics"]["avg_err"]["ci95"] >= 0 and data["timings"]["total_s"] > 0

    t2m = evaluate(
        tiny_pipeline,
        "t2m",
        dataset_dir,
        repeats=1,
        limit=3,
        evaluator=tiny_evaluator,
        vectorizer=HashVectorizer(),
        progress=False,
    )
    assert "avg_err" not in t2m.row("MaskControl").values and "fid" in t2m.row("MaskControl").values
    assert "| MaskControl | - | " in t2m.to_markdown()

    square = replace(get_protocol("hsi_square"), frames=48, num_prompts=2)
    hsi = evaluate(tiny_pipeline, square, None, schedule="none", progress=False)
    assert [r.name for r in hsi.rows] == ["Unconstrained", "MaskControl"]  # prompts: no ground-truth row
    assert set(hsi.row("MaskControl").values) == {
        "foot_skating",
        "max_acceleration",
        "bone_length_deviation",
        "constraint_error",
        "unsuccessful_rate",
    }
    # The rig solve runs by default: rigid bones; the decoder's motion without it is not rigid.
    assert hsi.row("MaskControl").values["bone_length_deviation"][0] < 1e-4
    raw = evaluate(tiny_pipeline, square, None, schedule="none", finish=False, progress=False)
    assert raw.row("MaskControl").values["bone_length_deviation"][0] > 1e-3
    assert raw.settings["finish"] is False and hsi.settings["finish"] is True


def test_compare_finish_pairs_rows_from_the_same_generations(tiny_pipeline, dataset_dir, tiny_evaluator):
    common = dict(
        repeats=2,
        limit=2,
        density="5",
        evaluator=tiny_evaluator,
        vectorizer=HashVectorizer(),
        progress=False,
    )
    both = evaluate(tiny_pipeline, "pelvis", dataset_dir, compare_finish=True, **common)
    assert [r.name for r in both.rows] == ["Real", "MaskControl", "MaskControl (no rig solve)"]
    finished, raw = both.row("MaskControl").values, both.row("MaskControl (no rig solve)").values
    # The unfinished row is the decoder's motion of the same generation: what a separate --no-finish run of
    # the same seeds measures, and not rigid; the finished one is.
    alone = evaluate(tiny_pipeline, "pelvis", dataset_dir, finish=False, **common)
    assert raw["avg_err"] == pytest.approx(alone.row("MaskControl").values["avg_err"], abs=1e-6)
    assert raw["fid"] == pytest.approx(alone.row("MaskControl").values["fid"], rel=1e-4, abs=1e-6)
    assert max(finished["bone_length_deviation"]) < 1e-4 < min(raw["bone_length_deviation"])
    seconds = both.timings["generation_s_per_sample"]
    assert 0 < seconds["MaskControl (no rig solve)"] < seconds["MaskControl"]
    table = both.to_markdown(details=False)
    assert "| s / motion |" in table and "| MaskControl (no rig solve) | Pelvis | " in table
    assert "| Real | - | " in table and "(0.00)" in table  # by-construction values marked
    with pytest.raises(InputError, match="needs the rig solve"):
        evaluate(tiny_pipeline, "pelvis", dataset_dir, limit=1, finish=False, compare_finish=True)


def test_logits_optimisation_lowers_the_control_error(tiny_pipeline, dataset_dir):
    tab5 = get_protocol("tab5")
    two_rows = replace(tab5, variants=(tab5.variants[0], tab5.variants[-1]))  # No Control, Full model
    result = evaluate(
        tiny_pipeline, two_rows, dataset_dir, repeats=1, limit=2, density="5", schedule="fast", progress=False
    )
    free, full = result.row("No Control").mean("avg_err"), result.row("Full model").mean("avg_err")
    assert full < 0.5 * free


# ------------------------------------------------------------------------------------------------ the CLI


def test_cli_end_to_end(tmp_path, tiny_model_dir, dataset_dir, capsys):
    model = tmp_path / "model"
    shutil.copytree(tiny_model_dir, model)
    evaluator = _tiny_evaluator(dataset_dir, word_dim=384)  # the CLI reads words with MiniLM's table
    save_component(evaluator, evaluator.config, model / "evaluator")
    out, md = tmp_path / "r.json", tmp_path / "t.md"
    code = main(
        [
            "evaluate",
            "--protocol",
            "pelvis",
            "--data",
            str(dataset_dir),
            "--model",
            str(model),
            "--limit",
            "3",
            "--repeats",
            "2",
            "--schedule",
            "none",
            "--density",
            "5",
            "--out",
            str(out),
            "--markdown",
            str(md),
            "--no-progress",
            "--seed",
            "1",
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert data["settings"]["samples"] == 3 and data["settings"]["density"] == "5"
    assert data["settings"]["seed"] == 1 and data["settings"]["evaluator"] is not None
    assert [r["name"] for r in data["rows"]] == ["Real", "MaskControl"]
    assert "| MaskControl | Pelvis |" in md.read_text()
    assert "| MaskControl | Pelvis |" in capsys.readouterr().out
    for bad in (
        ["--protocol", "nope"],
        ["--protocol", "pelvis", "--density", "7%"],
        ["--protocol", "pelvis", "--repeats", "x"],
        ["--protocol", "pelvis", "--schedule", "slow"],
    ):
        args = ["evaluate", *bad, "--data", str(dataset_dir), "--model", str(model), "--no-progress"]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and err.count("\n") == 1


def test_multimodality_when_asked(dataset_dir, tiny_evaluator):
    calls = []
    result = _run(
        "t2m", dataset_dir, tiny_evaluator, repeats=1, multimodality=True, generator=_recording(calls)
    )
    assert result.row("MaskControl").values["multimodality"] == [0.0]  # the oracle repeats itself
    assert "multimodality" not in result.row("Real").values
    assert len(calls) == 1 + 30 and len({r.seed for r in calls}) == 31
    assert (
        "multimodality"
        not in _run("t2m", dataset_dir, tiny_evaluator, repeats=1, generator=ground_truth_generator)
        .row("MaskControl")
        .values
    )
