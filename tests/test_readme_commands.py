"""Every command in the README's ```bash blocks runs as written (on the tiny model, via $MASKCONTROL_MODEL).

Each command line is matched by exactly one rule: RUN executes it in a scratch folder that holds the
repository's `examples/` (in README order, so `edit out/walk/joints.npy` finds the motion `generate` wrote);
PARSE_ONLY commands (servers, training for hours, other programs' flags) go through the real argument parser,
which is where a copied command with a stale flag fails; the rest are checked as the kind of thing they are
(make targets, scripts). A new kind of command fails the test until it gets a rule.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from maskcontrol.apps.cli import MODEL_ENV, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CLI = ".venv/bin/maskcontrol"

# Sizes the test shrinks (the command is otherwise run as written): (text in the README, text run, why).
SHRINK = [("--n 8000", "--n 16", "8,000 clips take 1 min 43 s; 16 show the same command works")]
# maskcontrol subcommands that are parsed, not run: (argv prefix, why).
PARSE_ONLY = [
    (["app"], "a server that runs until stopped (tests/test_app*.py drive it)"),
    (["serve"], "a server that runs until stopped (tests/test_server.py drives it)"),
    (["train"], "hours of training (tests/test_training.py trains every stage on the tiny preset)"),
    (["data", "import"], "needs the user's own BVH folder (tests/test_data_import.py imports one)"),
]


def readme_commands() -> list[str]:
    """The command lines of the README's bash blocks, comments and continuation lines joined."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        text = block.replace("\\\n", " ")
        for line in text.splitlines():
            command = re.split(r"\s+#\s", " " + line.strip(), maxsplit=1)[0].strip()
            if command and not command.startswith("#"):
                commands.append(command)
    return commands


def _maskcontrol_argv(words: list[str]) -> list[str] | None:
    if words[0] == CLI:
        return words[1:]
    if words[:3] == ["torchrun", "--nproc_per_node", "2"] and words[3:5] == ["-m", "maskcontrol"]:
        return words[5:]
    return None


def _kind(words: list[str]) -> str:
    if words[0] == "make":
        return "make"
    if words[0].startswith("scripts/"):
        return "script"
    argv = _maskcontrol_argv(words)
    if argv is None:
        raise AssertionError(f"README command of no known kind (give it a rule here): {shlex.join(words)}")
    if words[0] == "torchrun" or any(argv[: len(prefix)] == prefix for prefix, _ in PARSE_ONLY):
        return "parse"
    return "run"


def test_readme_has_the_commands_we_check():
    commands = readme_commands()
    assert commands[:2] == ["make demo", "make test"]  # the README starts with its two set-up commands
    kinds = [_kind(shlex.split(c)) for c in commands]
    assert kinds.count("run") >= 10
    for text, _, _ in SHRINK:  # a stale rule would hide nothing but mislead
        assert any(text in c for c in commands), text
    argvs = [_maskcontrol_argv(shlex.split(c)) or [] for c in commands]
    for prefix, _ in PARSE_ONLY:
        assert any(argv[: len(prefix)] == prefix for argv in argvs), prefix


def test_parsed_commands_have_valid_arguments():
    parser = build_parser()
    for command in readme_commands():
        words = shlex.split(command)
        kind = _kind(words)
        if kind == "make":
            targets = re.findall(r"^([a-z]+):", (ROOT / "Makefile").read_text(), re.M)
            assert words[1] in targets, command
        elif kind == "script":
            script = ROOT / words[0]
            assert script.is_file() and os.access(script, os.X_OK), command
            subprocess.run(["bash", "-n", str(script)], check=True)
        else:  # argparse exits (code 2) on an unknown flag or a missing argument
            try:
                parser.parse_args(_maskcontrol_argv(words))
            except SystemExit as exit_:
                pytest.fail(f"README command does not parse (exit {exit_.code}): {command}")


def test_run_commands_run_as_written(tmp_path, tiny_model_dir, monkeypatch, capsys):
    """In this process through the console script's own entry point (`main`), which spares a torch import per
    command; stdout and stderr are captured per command."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(MODEL_ENV, str(tiny_model_dir))
    ran = 0
    for command in readme_commands():
        words = shlex.split(command)
        if _kind(words) != "run":
            continue
        for text, replacement, _ in SHRINK:
            command = command.replace(text, replacement)
        code = main(shlex.split(command)[1:])
        captured = capsys.readouterr()
        assert code == 0, f"{command}\n{captured.err[-2000:]}"
        ran += 1
    assert ran >= 10
    # What the commands promise to write is there.
    for path in ("out/walk/motion.bvh", "out/zigzag/report.json", "out/edit_span/joints.npy", "clip.mp4"):
        assert (tmp_path / path).is_file(), path
