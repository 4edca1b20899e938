"""The bad-input corpus (tests/bad_inputs/cases.json): every malformed or hostile input gives one clear line.

For each case the CLI (`maskcontrol.apps.cli.main`, in-process) must exit with code 2, print exactly one line
on stderr starting with "error:" (no traceback) that contains the case's expected text, print nothing on
stdout, and leave no file behind: the --out folder does not exist or stays empty, and no temporary file
appears under the test's folders, the corpus or the model folder. Cases with an `api` entry also call that
library function, which must raise `InputError` with a one-line message. A few cases run in a real subprocess
to prove the exit code and the clean stderr end to end. Large inputs (a 50 MB JSON, 100k nested lists) are
written at test time.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from maskcontrol.apps.cli import main
from maskcontrol.errors import InputError

CORPUS = Path(__file__).resolve().parent / "bad_inputs"
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
MANIFEST = json.loads((CORPUS / "cases.json").read_text(encoding="utf-8"))
CASES = MANIFEST["cases"]
BY_ID = {case["id"]: case for case in CASES}
MAX_MESSAGE = 1000  # characters: a message must stay readable even when the input is huge
SUBPROCESS_CASES = [
    "control_nan_position",
    "text_lone_surrogate",
    "length_abc",
    "model_weights_truncated",
    "motion_huge_declared_shape",
]


# ------------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def generated_inputs(tmp_path_factory) -> dict[str, Path]:
    """The inputs too big (or too silly) to commit, written once per session."""
    folder = tmp_path_factory.mktemp("generated_bad_inputs")
    deep = folder / "deep_nesting.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    big = folder / "json_50mb.json"
    target = json.dumps({"joint": "pelvis", "frame": 10, "position": [0.0, 0.9, 1.0]})
    count = 50 * 1024 * 1024 // (len(target) + 1) + 1
    with big.open("w") as f:  # well-formed JSON of a little over 50 MB
        f.write('{"length": 120, "targets": [')
        f.write(",".join([target] * count))
        f.write("]}")
    assert big.stat().st_size > 50 * 1024 * 1024
    polygon = folder / "polygon_1001.json"
    angles = np.linspace(0, 2 * np.pi, 1001, endpoint=False)
    vertices = [[round(float(np.cos(a)), 6), round(float(np.sin(a)), 6)] for a in angles]
    polygon.write_text(json.dumps({"objectives": [{"type": "stay_in_region", "polygon": vertices}]}))
    return {"deep_nesting": deep, "json_50mb": big, "polygon_1001": polygon}


def _huge_header_npy() -> bytes:
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (100000000000, 22, 3), }"
    header = (header + " " * (117 - len(header)) + "\n").encode()
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + b"\0" * 264


def _edit_config(path: Path, change) -> None:
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def mutate_model(mutation: str, folder: Path) -> Path:
    """Damage a copy of the tiny model in `folder` as `mutation` says; returns the model folder to pass."""
    import safetensors.torch

    from maskcontrol.models.checkpoint import NORMALIZER_FILE, PIPELINE_FILE

    tok, tr = folder / "tokenizer", folder / "transformer"
    weights = tok / "model.safetensors"
    normalizer = folder / NORMALIZER_FILE

    def config(**fields):
        return lambda: _edit_config(tok / "config.json", lambda m: m["config"].update(**fields))

    def width(factor):
        return lambda m: m["config"].update(width=m["config"]["width"] * factor)

    actions = {
        "folder_missing": lambda: shutil.rmtree(folder),
        "missing_tokenizer": lambda: shutil.rmtree(tok),
        "missing_weights": lambda: (tr / "model.safetensors").unlink(),
        "missing_config": lambda: (tr / "config.json").unlink(),
        "missing_pipeline_json": lambda: (folder / PIPELINE_FILE).unlink(),
        "missing_normalizer": lambda: normalizer.unlink(),
        "config_not_json": lambda: (tok / "config.json").write_text("{nope"),
        "config_non_utf8": lambda: (tok / "config.json").write_bytes(b"\xff\xfe{}"),
        "config_top_level_array": lambda: (tok / "config.json").write_text("[]"),
        "config_other_component": lambda: shutil.copy(tr / "config.json", tok / "config.json"),
        "config_wrong_width": lambda: _edit_config(tok / "config.json", width(2)),
        "config_width_string": config(width="abc"),
        "config_huge_width": config(width=10**12),
        "config_unknown_field": config(bogus=1),
        "config_format_2": lambda: _edit_config(tok / "config.json", lambda m: m.update(format=2)),
        "weights_truncated": lambda: weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2]),
        "weights_corrupted_header": lambda: weights.write_bytes(
            weights.read_bytes()[:8] + b"\x00\xff" * 16 + weights.read_bytes()[40:]
        ),
        "weights_pickle_renamed": lambda: torch.save(_state(weights), weights),
        "weights_empty": lambda: weights.write_bytes(b""),
        "weights_nan": lambda: safetensors.torch.save_file(
            {
                k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
                for k, v in _state(weights).items()
            },
            str(weights),
        ),
        "pipeline_json_array": lambda: (folder / PIPELINE_FILE).write_text("[]"),
        "pipeline_json_non_utf8": lambda: (folder / PIPELINE_FILE).write_bytes(b"\xff{}"),
        "pipeline_text_encoder_number": lambda: (folder / PIPELINE_FILE).write_text(
            '{"format": 1, "text_encoder": 5}'
        ),
        "normalizer_pickled": lambda: normalizer.write_bytes(
            _npy(np.array([{"mean": 0}], dtype=object), True)
        ),
        "normalizer_wrong_shape": lambda: normalizer.write_bytes(_npy(np.ones((3, 263), np.float32))),
        "normalizer_strings": lambda: normalizer.write_bytes(_npy(np.full((2, 263), "a"))),
        "normalizer_huge_declared_shape": lambda: normalizer.write_bytes(_huge_header_npy()),
    }
    actions[mutation]()
    return folder


def _state(weights: Path) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file as private copies (we overwrite the file next)."""
    import safetensors.torch

    return {name: tensor.clone() for name, tensor in safetensors.torch.load(weights.read_bytes()).items()}


def _npy(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=allow_pickle)
    return buffer.getvalue()


@pytest.fixture(scope="session")
def model_variants(tmp_path_factory):
    """mutation name -> a damaged copy of the tiny model (made on first use)."""
    made: dict[str, Path] = {}

    def get(mutation: str, base: Path) -> Path:
        if mutation not in made:
            folder = tmp_path_factory.mktemp(f"model_{mutation}") / "model"
            shutil.copytree(base, folder)
            made[mutation] = mutate_model(mutation, folder)
        return made[mutation]

    return get


# ------------------------------------------------------------------------------------------------ helpers


def _snapshot(*folders: Path) -> set[str]:
    """Every path (files and folders) under the given folders."""
    paths: set[str] = set()
    for folder in folders:
        if folder.exists():
            paths.update(str(p) for p in folder.rglob("*"))
    return paths


def _fill(value, values: dict[str, str]):
    """Placeholders in an argv string / API argument: {file}, {out}, ... and {repeat:TEXT:N}."""
    if isinstance(value, list):
        return [_fill(v, values) for v in value]
    if isinstance(value, dict):
        return {k: _fill(v, values) for k, v in value.items()}
    if not isinstance(value, str):
        return value
    repeat = re.fullmatch(r"\{repeat:(.*):(\d+)\}", value, flags=re.DOTALL)
    if repeat:
        return repeat.group(1) * int(repeat.group(2))
    for key, replacement in values.items():
        value = value.replace("{" + key + "}", replacement)
    return value


class Prepared:
    def __init__(self, case: dict, tmp_path: Path, request) -> None:
        self.case = case
        self.tmp = tmp_path
        self.out = tmp_path / "out"
        self.inputs = tmp_path / "inputs"
        self.inputs.mkdir()
        self.watched = [tmp_path, CORPUS]
        values = {"tmp": str(tmp_path), "out": str(self.out), "examples": str(EXAMPLES)}
        if "file" in case:
            copy = self.inputs / case["file"]
            shutil.copyfile(CORPUS / case["file"], copy)
            values["file"] = str(copy)
        elif "generate" in case:
            generated = request.getfixturevalue("generated_inputs")[case["generate"]]
            values["file"] = str(generated)
            self.watched.append(generated.parent)
        uses_model = "{model}" in json.dumps([case.get("argv"), case.get("api")])
        if uses_model:
            base = request.getfixturevalue("tiny_model_dir")
            model = base
            if "model" in case:
                model = request.getfixturevalue("model_variants")(case["model"], base)
            values["model"] = str(model)
            self.watched.append(model.parent if "model" in case else model)
        if case.get("skip_if_cuda") and torch.cuda.is_available():
            pytest.skip("a CUDA GPU is present")
        self.values = values
        for folder in case.get("setup_dirs", []):
            Path(_fill(folder, values)).mkdir(parents=True)
        for file in case.get("setup_files", []):
            Path(_fill(file, values)).write_text("taken")
        if case.get("out_exists"):
            self.out.mkdir(exist_ok=True)
        self.before = _snapshot(*self.watched)

    def check_nothing_written(self) -> None:
        left = list(self.out.iterdir()) if self.out.exists() else []
        assert not left, f"files left in --out: {left}"
        after = _snapshot(*self.watched)
        assert after == self.before, f"paths appeared or vanished: {sorted(after ^ self.before)[:5]}"


def _check_line(text: str, expected: str) -> None:
    assert "Traceback" not in text
    assert text.endswith("\n") and text.count("\n") == 1, f"not exactly one line: {text[:500]!r}"
    assert text.startswith("error: "), text[:200]
    assert expected in text, f"expected {expected!r} in {text[:300]!r}"
    assert len(text) <= MAX_MESSAGE, f"message of {len(text)} characters"


def _api_function(name: str):
    from maskcontrol.generation import control, objectives, pipeline, timeline
    from maskcontrol.motion import io as motion_io
    from maskcontrol.motion import skeleton as sk

    functions = {
        "load_control": control.load_control,
        "validate_length": sk.validate_length,
        "load_objective": objectives.load_objective,
        "resolve_objective": objectives.resolve_objective,
        "hsi_preset": objectives.hsi_preset,
        "load_motion": motion_io.load_motion,
        "validate_texts": pipeline.validate_texts,
        "from_pretrained": pipeline.MaskControlPipeline.from_pretrained,
        "load_timeline": timeline.load_timeline,
    }
    return functions[name]


# ------------------------------------------------------------------------------------------------ tests


def test_corpus_is_complete():
    assert len(CASES) >= 40 and len(BY_ID) == len(CASES), "duplicate or missing case ids"
    named = {case["file"] for case in CASES if "file" in case}
    present = {p.name for p in CORPUS.iterdir()} - {"cases.json"}
    assert named == present, f"unreferenced: {sorted(present - named)}, missing: {sorted(named - present)}"
    for case in CASES:
        assert case.get("argv") is not None or "api" in case, case["id"]
        assert case["error"], case["id"]


@pytest.mark.parametrize("case_id", [c["id"] for c in CASES if c.get("argv") is not None])
def test_cli_rejects_bad_input(case_id, tmp_path, request, capsys, monkeypatch):
    case = BY_ID[case_id]
    monkeypatch.chdir(tmp_path)  # a stray relative write would show up in the snapshot
    prepared = Prepared(case, tmp_path, request)
    argv = _fill(case["argv"], prepared.values)
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse usage errors
        code = exit_.code
    captured = capsys.readouterr()
    assert code == 2, f"exit code {code}; stderr: {captured.err[:500]!r}"
    _check_line(captured.err, case["error"])
    assert captured.out == "", f"stdout: {captured.out[:300]!r}"
    prepared.check_nothing_written()


@pytest.mark.parametrize("case_id", [c["id"] for c in CASES if "api" in c])
def test_api_raises_input_error(case_id, tmp_path, request, monkeypatch):
    case = BY_ID[case_id]
    monkeypatch.chdir(tmp_path)
    prepared = Prepared(case, tmp_path, request)
    api = _fill(case["api"], prepared.values)
    function = _api_function(api["fn"])
    with pytest.raises(InputError) as info:
        function(*api.get("args", []), **api.get("kwargs", {}))
    message = str(info.value)
    assert "\n" not in message and "\r" not in message and 0 < len(message) <= MAX_MESSAGE, message[:300]
    assert case.get("api_error", case["error"]) in message, message[:300]
    prepared.check_nothing_written()


def _subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parent.parent / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


@pytest.mark.parametrize("case_id", SUBPROCESS_CASES)
def test_subprocess_exit_code_2_and_one_clean_line(case_id, tmp_path, request):
    case = BY_ID[case_id]
    prepared = Prepared(case, tmp_path, request)
    argv = _fill(case["argv"], prepared.values)
    # Arguments travel as bytes: a lone surrogate becomes the undecodable byte it stands for (b"\xff").
    argv = [os.fsencode(a) for a in argv]
    result = subprocess.run(
        [os.fsencode(sys.executable), b"-m", b"maskcontrol.apps.cli", *argv],
        cwd=tmp_path,
        capture_output=True,
        timeout=300,
        env=_subprocess_env(),
    )
    stderr = result.stderr.decode("utf-8", errors="replace")
    assert result.returncode == 2, stderr[-2000:]
    _check_line(stderr, case["error"])
    assert result.stdout == b""
    prepared.check_nothing_written()


def test_non_ascii_text_works(tmp_path, tiny_model_dir, capsys):
    """Accents, CJK, emoji and typographic quotes are text, not bad input."""
    text = "une personne marche vers l’avant, très lentement — 一个人向前走 🚶"
    out = tmp_path / "out"
    code = main(
        [
            "generate",
            text,
            "--model",
            str(tiny_model_dir),
            "--out",
            str(out),
            "--no-video",
            "--length",
            "40",
            "--schedule",
            "none",
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["text"] == text
    assert np.isfinite(np.load(out / "joints.npy")).all()


def test_pickle_is_never_loaded(tmp_path):
    """A pickle whose loading would run code is refused unread wherever a user file is read."""
    from maskcontrol.generation.control import load_control
    from maskcontrol.motion.io import load_motion

    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (Path.touch, (marker,))

    payload = pickle.dumps(Exploit())
    for name, loader in (("m.npy", load_motion), ("c.npy", load_control)):
        (tmp_path / name).write_bytes(payload)
        with pytest.raises(InputError):
            loader(tmp_path / name)
        (tmp_path / name).write_bytes(_npy(np.array([Exploit()], dtype=object), allow_pickle=True))
        marker.unlink(missing_ok=True)  # np.save itself does not run __reduce__'s result, but be sure
        with pytest.raises(InputError):
            loader(tmp_path / name)
    assert not marker.exists()
