"""The training loop (`training.fit`) on `tiny` stages: learning, checkpoints, exact resume (in process and
after `kill -9` of the CLI), and data parallelism with `torchrun` (2 processes, gloo) ending with
identical ranks.

The data set is a small HumanML3D-layout folder cut from the real clip examples/000612.npy.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch
from servers import free_port

from maskcontrol.apps.cli import main as cli_main
from maskcontrol.data.dataset import MotionRecord
from maskcontrol.errors import InputError
from maskcontrol.models.checkpoint import load_component, load_model_normalizer
from maskcontrol.models.config import preset
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import MaskedTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.training.loop import (
    DUMP_RANK_STATE_ENV,
    Distributed,
    TrainConfig,
    _rank_batch,
    fit,
    training_state_path,
)
from maskcontrol.training.stages import TokenizerStage, TransformerStage, motion_latent

CPU = Distributed(device=torch.device("cpu"))
# (start, end) frames of the real 199-frame clip: 8 training clips, 2 validation clips.
TRAIN_CROPS = [(0, 199), (10, 180), (30, 199), (0, 150), (20, 140), (5, 120), (60, 199), (40, 190)]
VAL_CROPS = [(50, 199), (15, 130)]
CAPTIONS = [
    "a person walks forward",
    "someone walks and turns",
    "a man steps ahead slowly",
    "the person walks",
    "a person strides forward",
    "someone moves ahead",
    "a man walks then stops",
    "the person paces forward",
    "a person walks to the left",
    "someone walks quickly",
]
SUBPROCESS_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory, real_features) -> Path:
    """A HumanML3D-layout folder: crops of the real clip, one whole-clip caption each."""
    root = tmp_path_factory.mktemp("train_data")
    (root / "new_joint_vecs").mkdir()
    (root / "texts").mkdir()
    features = real_features.astype(np.float32)
    splits: dict[str, list[str]] = {"train": [], "val": []}
    crops = [("train", c) for c in TRAIN_CROPS] + [("val", c) for c in VAL_CROPS]
    for i, ((split, (start, end)), caption) in enumerate(zip(crops, CAPTIONS, strict=True)):
        name = f"{i:06d}"
        np.save(root / "new_joint_vecs" / f"{name}.npy", features[start:end])
        tokens = " ".join(f"{w}/X" for w in caption.split())
        (root / "texts" / f"{name}.txt").write_text(f"{caption}#{tokens}#0.0#0.0\n")
        splits[split].append(name)
    (root / "train.txt").write_text("\n".join(splits["train"]) + "\n")
    (root / "val.txt").write_text("\n".join(splits["val"]) + "\n")
    (root / "test.txt").write_text("\n".join(splits["val"]) + "\n")
    np.save(root / "Mean.npy", features.mean(0))
    np.save(root / "Std.npy", features.std(0) + 1e-3)
    return root


def tokenizer_task(data_dir: Path, model_dir: Path, seed: int = 0) -> TokenizerStage:
    torch.manual_seed(seed)  # the initial weights
    return TokenizerStage(data_dir, model_dir, preset("tiny").tokenizer)


def transformer_task(data_dir: Path, model_dir: Path, seed: int = 0) -> TransformerStage:
    torch.manual_seed(seed)
    return TransformerStage(data_dir, model_dir, preset("tiny").transformer)


TOKENIZER_FIT = dict(batch_size=8, lr=2e-3, warmup_steps=5, eval_every=0, log_every=10)
TRANSFORMER_FIT = dict(batch_size=4, lr=2e-3, warmup_steps=5, eval_every=0, log_every=10)


def train(task, out_dir: Path, steps: int, *, resume: bool = False, **overrides) -> list[float]:
    """fit() on CPU; returns the logged training losses (averages over log_every steps)."""
    losses: list[float] = []
    config = TrainConfig(steps=steps, **overrides)
    fit(
        task,
        config,
        out_dir,
        resume=resume,
        distributed=CPU,
        on_log=lambda step, total, logged: losses.append(logged["loss"]),
    )
    return losses


@pytest.fixture(scope="session")
def trained_tokenizer(tmp_path_factory, data_dir) -> tuple[Path, list[float]]:
    """A model folder with a tokenizer trained 40 steps, and its logged losses."""
    model_dir = tmp_path_factory.mktemp("model")
    torch.set_num_threads(1)
    losses = train(
        tokenizer_task(data_dir, model_dir), model_dir / "tokenizer", 40, save_every=20, **TOKENIZER_FIT
    )
    return model_dir, losses


def assert_same_state(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if a[k].dtype != b[k].dtype or not torch.equal(a[k], b[k])]
    assert not different, f"tensors differ: {different}"


# ------------------------------------------------------------------------------------------- learning + files


def test_tokenizer_loss_decreases_and_checkpoint_loads(trained_tokenizer):
    model_dir, losses = trained_tokenizer
    assert len(losses) == 4
    assert losses[-1] < 0.85 * losses[0], losses  # measured 0.68..0.77 (init seeds 0-2)
    tokenizer = load_component(MotionTokenizer, model_dir / "tokenizer")
    assert all(bool(layer.initialized) for layer in tokenizer.quantizer.layers)
    state = torch.load(training_state_path(model_dir / "tokenizer"), weights_only=True)
    # 708 windows of 64 frames: 88 batches of 8 per epoch, so 40 steps stay in epoch 0.
    assert state["step"] == 40 and (state["extra"]["epoch"], state["extra"]["batch_in_epoch"]) == (0, 40)
    assert_same_state(state["extra"]["model"], tokenizer.state_dict())
    assert (model_dir / "normalizer.npy").is_file() and (model_dir / "pipeline.json").is_file()


def test_transformer_loss_decreases_and_checkpoint_loads(trained_tokenizer, data_dir):
    model_dir, _ = trained_tokenizer
    task = transformer_task(data_dir, model_dir)
    out = model_dir / "transformer"
    losses = train(task, out, 40, save_every=20, **TRANSFORMER_FIT)
    assert len(losses) == 4
    assert losses[-1] < 0.85 * losses[0], losses  # measured 0.69..0.73 (init seeds 0-2)
    loaded = load_component(MaskedTransformer, out)
    assert_same_state(loaded.state_dict(), task.module.state_dict())
    state = torch.load(training_state_path(out), weights_only=True)
    # 8 clips: 2 batches of 4 per epoch; the last step ends epoch 19.
    assert state["step"] == 40 and (state["extra"]["epoch"], state["extra"]["batch_in_epoch"]) == (19, 2)


def test_resume_without_checkpoint_is_an_input_error(data_dir, tmp_path):
    task = tokenizer_task(data_dir, tmp_path)
    with pytest.raises(InputError, match="nothing to resume"):
        train(task, tmp_path / "tokenizer", 4, resume=True, save_every=2, **TOKENIZER_FIT)


def test_rank_batches_split_the_global_batch():
    order = torch.randperm(40, generator=torch.Generator().manual_seed(0)).tolist()
    for batch_index in range(5):
        shares = [_rank_batch(order, batch_index, 8, rank, 2) for rank in range(2)]
        assert all(len(share) == 4 for share in shares)
        assert not set(shares[0]) & set(shares[1])
        assert shares[0] + shares[1] == order[batch_index * 8 : (batch_index + 1) * 8]
    assert _rank_batch(order, 1, 8, 0, 1) == order[8:16]


# ------------------------------------------------------------------------------------------- exact resume


class Interrupt(Exception):
    pass


def test_a_short_last_log_interval_is_averaged_over_its_own_steps(data_dir, tmp_path):
    # 5 steps logged every 3: the second log covers steps 4 and 5 only, not 3 steps' worth of divisor.
    options = {**TOKENIZER_FIT, "batch_size": 4}
    per_step = train(
        tokenizer_task(data_dir, tmp_path / "a"),
        tmp_path / "a" / "tokenizer",
        5,
        **{**options, "log_every": 1},
    )
    logged = train(
        tokenizer_task(data_dir, tmp_path / "b"),
        tmp_path / "b" / "tokenizer",
        5,
        **{**options, "log_every": 3},
    )
    assert logged == pytest.approx([np.mean(per_step[:3]), np.mean(per_step[3:])], rel=1e-5)


@pytest.mark.parametrize("stage", ["tokenizer", "transformer"])
def test_resume_in_a_new_task_is_bit_identical(stage, trained_tokenizer, data_dir, tmp_path):
    """N steps in one go == k steps, a crash, then a fresh task (other initial weights) resuming to N."""
    model_dir, _ = trained_tokenizer
    steps, save_every, crash_at = 14, 5, 12  # checkpoints at 5 and 10; the crash loses steps 11 and 12
    # Resuming at step 10 lands inside the warm-up and before a milestone: the schedule must resume too.
    options = {
        **(TOKENIZER_FIT if stage == "tokenizer" else TRANSFORMER_FIT),
        "log_every": 1,
        "warmup_steps": 16,
        "milestones": (12,),
        "gamma": 0.5,
    }
    cls = MotionTokenizer if stage == "tokenizer" else MaskedTransformer

    def new_task(run: str, seed: int):
        if stage == "tokenizer":
            return tokenizer_task(data_dir, tmp_path / run, seed)
        return transformer_task(data_dir, model_dir, seed)  # reads the trained tokenizer

    def crash(step: int, total: int, logged: dict) -> None:
        if step == crash_at:
            raise Interrupt

    config = TrainConfig(steps=steps, save_every=save_every, **options)
    reference = new_task("a", seed=0)
    fit(reference, config, tmp_path / "a" / stage, distributed=CPU)
    with pytest.raises(Interrupt):
        fit(new_task("b", seed=0), config, tmp_path / "b" / stage, distributed=CPU, on_log=crash)
    assert torch.load(training_state_path(tmp_path / "b" / stage), weights_only=True)["step"] == 10
    resumed = new_task("b", seed=1)
    fit(resumed, config, tmp_path / "b" / stage, resume=True, distributed=CPU)
    assert_same_state(reference.module.state_dict(), resumed.module.state_dict())
    assert_same_state(
        load_component(cls, tmp_path / "a" / stage).state_dict(),
        load_component(cls, tmp_path / "b" / stage).state_dict(),
    )


# ------------------------------------------------------------------------------------------- subprocesses


STAGES = ("tokenizer", "transformer", "residual", "control", "evaluator")
# What a stage reads from its model folder (trained before it).
NEEDS = {"tokenizer": (), "transformer": ("tokenizer",), "residual": ("tokenizer",),
         "control": ("tokenizer", "transformer"), "evaluator": ()}  # fmt: skip


def cli_train(data_dir: Path, model_dir: Path, *extra: str, stage: str = "tokenizer") -> list[str]:
    """Arguments of `maskcontrol train STAGE` on the test data (tiny preset, CPU)."""
    return [
        "train",
        stage,
        "--data",
        str(data_dir),
        "--model",
        str(model_dir),
        "--preset",
        "tiny",
        "--batch-size",
        "8",
        "--lr",
        "2e-3",
        "--eval-every",
        "0",
        "--log-every",
        "1000",
        "--device",
        "cpu",
        *extra,
    ]


def subprocess_env(**extra: str) -> dict[str, str]:
    env = {
        k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_PORT")
    }
    return {**env, **SUBPROCESS_ENV, **extra}


@pytest.fixture(scope="session")
def base_model_dir(tmp_path_factory, data_dir) -> Path:
    """A tiny model folder with a briefly trained tokenizer and transformer (what later stages read)."""
    root = tmp_path_factory.mktemp("base_model")
    for stage in ("tokenizer", "transformer"):
        assert cli_main(cli_train(data_dir, root, "--steps", "4", stage=stage)) == 0
    return root


def model_folder(base: Path, target: Path, stage: str) -> Path:
    """A model folder for training `stage`: the base's pipeline files and the components the stage reads."""
    target.mkdir(parents=True)
    if NEEDS[stage]:
        for name in ("pipeline.json", "normalizer.npy"):
            shutil.copy(base / name, target / name)
        for component in NEEDS[stage]:
            shutil.copytree(base / component, target / component)
    return target


@pytest.mark.parametrize("stage", STAGES)
def test_cli_resume_after_kill_9_is_bit_identical(data_dir, base_model_dir, tmp_path, stage):
    """`maskcontrol train STAGE` killed with SIGKILL after its first checkpoint, then run again with --resume,
    ends with the same weights as an uninterrupted run (the same CLI code, in this process, on one thread)."""
    steps = ["--steps", "30", "--save-every", "5", "--warmup", "20"]  # a resume inside the warm-up
    python = [sys.executable, "-m", "maskcontrol"]
    run, ref = (
        model_folder(base_model_dir, tmp_path / "run", stage),
        model_folder(base_model_dir, tmp_path / "ref", stage),
    )
    log = tmp_path / "victim.log"
    with log.open("wb") as sink:
        victim = subprocess.Popen(
            [*python, *cli_train(data_dir, run, *steps, stage=stage)],
            env=subprocess_env(),
            stdout=sink,
            stderr=subprocess.STDOUT,
        )
    state_file = training_state_path(run / stage)
    deadline = time.monotonic() + 120
    while not state_file.exists():
        if victim.poll() is not None:
            pytest.fail(f"training ended with code {victim.returncode}: {log.read_text()[-2000:]}")
        assert time.monotonic() < deadline, "no checkpoint after 120 s"
        time.sleep(0.005)
    assert victim.poll() is None, "the run ended before it could be killed: raise --steps"
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait(timeout=30)
    assert victim.returncode == -signal.SIGKILL
    killed_at = torch.load(state_file, weights_only=True)["step"]
    assert 5 <= killed_at < 30 and killed_at % 5 == 0

    resumed = subprocess.Popen(
        [*python, *cli_train(data_dir, run, *steps, "--resume", stage=stage)],
        env=subprocess_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert cli_main(cli_train(data_dir, ref, *steps, stage=stage)) == 0  # meanwhile: the reference
    finally:
        _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err.decode()[-2000:]
    assert torch.load(state_file, weights_only=True)["step"] == 30
    assert_same_state(
        safetensors.torch.load_file(ref / stage / "model.safetensors"),
        safetensors.torch.load_file(run / stage / "model.safetensors"),
    )


@pytest.mark.parametrize("stage", STAGES)
def test_torchrun_two_processes_end_identical(data_dir, base_model_dir, tmp_path, stage):
    """2-process DDP (gloo): parameters and buffers equal on both ranks, for every stage.

    For the tokenizer, 8 steps see the first-batch codebook init, dead-code resets and ranks drawing
    different quantize-dropout depths (rank 0's is used), so each of its synchronisations (EMA codebooks,
    counts, sums) is exercised."""
    model = model_folder(base_model_dir, tmp_path / "m", stage)
    dump = tmp_path / "ranks"
    torchrun = Path(sys.executable).with_name("torchrun")
    launcher = [str(torchrun)] if torchrun.is_file() else [sys.executable, "-m", "torch.distributed.run"]
    command = [
        *launcher,
        "--nproc_per_node",
        "2",
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(free_port()),
        "-m",
        "maskcontrol",
        *cli_train(data_dir, model, "--steps", "8", "--save-every", "4", "--warmup", "2", stage=stage),
    ]
    done = subprocess.run(
        command, env=subprocess_env(**{DUMP_RANK_STATE_ENV: str(dump)}), capture_output=True, timeout=180
    )  # ranks out of step would hang in a collective
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    rank0 = safetensors.torch.load_file(dump / "rank0.safetensors")
    rank1 = safetensors.torch.load_file(dump / "rank1.safetensors")
    assert_same_state(rank0, rank1)
    if stage == "tokenizer":
        assert any("code_count" in k for k in rank0) and any("codebook" in k for k in rank0)
    assert_same_state(rank0, safetensors.torch.load_file(model / stage / "model.safetensors"))
    assert torch.load(training_state_path(model / stage), weights_only=True)["step"] == 8


def test_token_cache_gives_the_tokens_of_the_crops(tiny_pipeline, real_features, tmp_path):
    """Cached ids of a crop = the tokenizer's ids of that crop: exactly for a whole clip, away from the crop's
    edges for any other (the cache's tokens see the clip around a crop, an encoded crop sees padding)."""
    from maskcontrol.data.dataset import MotionRecord
    from maskcontrol.training.token_cache import TokenCache

    tokenizer, normalizer = tiny_pipeline.tokenizer, tiny_pipeline.normalizer
    records = [MotionRecord("a", real_features[:199], []), MotionRecord("b", real_features[7:150], [])]
    cache = TokenCache.build(tokenizer, normalizer, records, path=tmp_path / "cache.pt")
    assert (tmp_path / "cache.pt").is_file()
    again = TokenCache.build(tokenizer, normalizer, records, path=tmp_path / "cache.pt")  # loaded, same key
    assert again.key == cache.key and torch.equal(again.phases[1][0], cache.phases[1][0])

    def encoded(record: int, start: int, length: int) -> torch.Tensor:
        clip = normalizer.normalize(records[record].features[start : start + length]).astype(np.float32)
        with torch.no_grad():
            return tokenizer.encode(torch.from_numpy(clip)[None])[0]  # (N, Q)

    whole, tokens = cache.codes(torch.tensor([0]), torch.tensor([0]), torch.tensor([196]), 50)
    assert tokens.tolist() == [49] and torch.equal(whole[0, :49], encoded(0, 0, 196))
    assert (whole[0, 49:] == -1).all()
    for record, start, length in ((0, 13, 120), (1, 6, 80), (0, 2, 64)):
        ids, _ = cache.codes(torch.tensor([record]), torch.tensor([start]), torch.tensor([length]), 49)
        inner = slice(4, length // 4 - 4)  # beyond the receptive field of the edges (4 tokens)
        agree = (ids[0, inner] == encoded(record, start, length)[inner]).float().mean()
        assert agree > 0.9, (record, start, length, float(agree))
    changed = TokenCache.build(tokenizer, normalizer, records[:1], path=tmp_path / "cache.pt")
    assert changed.key != cache.key and len(changed.phases[0]) == 1  # other clips: rebuilt


def test_cli_layers_sets_the_residual_transformers_depth(data_dir, base_model_dir, tmp_path, capsys):
    """`--layers` (the 2-layer residual transformer that fits the bundle) is saved in the component's config
    and gives that many encoder layers; a stage it does not apply to, or a count below 1, is refused."""
    from maskcontrol.models.transformer import ResidualTransformer

    model = model_folder(base_model_dir, tmp_path / "m", "residual")
    assert cli_main(cli_train(data_dir, model, "--steps", "2", "--layers", "1", stage="residual")) == 0
    residual = load_component(ResidualTransformer, model / "residual")
    assert residual.config.num_layers == 1 != preset("tiny").residual.num_layers
    assert sum(isinstance(m, torch.nn.TransformerEncoderLayer) for m in residual.modules()) == 1
    capsys.readouterr()
    other = model_folder(base_model_dir, tmp_path / "c", "control")
    assert cli_main(cli_train(data_dir, other, "--steps", "1", "--layers", "2", stage="control")) == 2
    assert "--layers applies to the transformer and residual stages" in capsys.readouterr().err
    assert cli_main(cli_train(data_dir, model, "--steps", "1", "--layers", "0", stage="transformer")) == 2
    assert "--layers must be at least 1" in capsys.readouterr().err
    assert not (other / "control").exists()


# ------------------------------------------------------------------------------------------ the decoder stage


def test_ground_contacts_and_the_slip_loss_measure_grounded_feet_only():
    from maskcontrol.motion.quality import foot_contact_pairs
    from maskcontrol.training.losses import contact_slip_loss

    frames = 6
    joints = torch.zeros(2, frames, sk.NUM_JOINTS, 3)
    joints[..., 1] = 0.5  # everything in the air ...
    joints[0, :, sk.LEFT_FOOT, 1] = 0.01  # ... but sample 0's left toes, on the ground, sliding 1 cm a frame
    joints[0, :, sk.LEFT_FOOT, 0] = 0.01 * torch.arange(frames)
    joints[1, :, sk.RIGHT_FOOT, 0] = 0.5 * torch.arange(frames)  # sample 1's right toes swing in the air
    contacts = torch.from_numpy(foot_contact_pairs(joints, [4, frames], height=0.05))  # (2, 5, 2)
    assert contacts[0, :3, 0].all() and not contacts[0, 3:].any()  # only inside sample 0's 4 frames
    assert not contacts[1].any()
    slip = contact_slip_loss(joints, contacts)
    assert slip.item() == pytest.approx(0.01 * sk.FPS)  # 0.2 m/s
    assert contact_slip_loss(joints, torch.zeros_like(contacts)).item() == 0.0


def test_the_decoder_stage_trains_only_the_decoder_and_resumes(data_dir, base_model_dir, tmp_path):
    """`train decoder` fine-tunes the tokenizer's decoder in place: encoder and codebooks (hence every token
    id) are unchanged bit for bit, the decoder is not; its state is the stage's own, and a run resumed from a
    checkpoint ends where an uninterrupted one does."""
    from maskcontrol.training.token_cache import fingerprint

    extra = ["--generated", "8", "--warmup", "2", "--save-every", "3"]
    run, ref = (
        model_folder(base_model_dir, tmp_path / "run", "control"),
        model_folder(base_model_dir, tmp_path / "ref", "control"),
    )
    before = load_component(MotionTokenizer, run / "tokenizer")
    assert cli_main(cli_train(data_dir, run, "--steps", "3", *extra, stage="decoder")) == 0
    assert cli_main(cli_train(data_dir, run, "--steps", "6", *extra, "--resume", stage="decoder")) == 0
    assert cli_main(cli_train(data_dir, ref, "--steps", "6", *extra, stage="decoder")) == 0
    after = load_component(MotionTokenizer, run / "tokenizer")
    old, new = before.state_dict(), after.state_dict()
    frozen = [k for k in old if not k.startswith("decoder.")]
    assert frozen and all(torch.equal(old[k], new[k]) for k in frozen)
    assert any(not torch.equal(old[k], new[k]) for k in old if k.startswith("decoder."))
    records = [MotionRecord("a", np.zeros((40, 263), np.float32), [])]
    normalizer = load_model_normalizer(run)
    assert fingerprint(before, normalizer, records) == fingerprint(after, normalizer, records)
    state = run / "training_state"
    assert torch.load(state / "decoder.pt", weights_only=True)["step"] == 6
    assert not (state / "tokenizer.pt").exists()  # the tokenizer stage's state is its own
    assert (state / "generated_train_8_0.pt").is_file()  # sampled once, beside the state
    reference = safetensors.torch.load_file(str(state / "decoder_reference.safetensors"))
    assert all(torch.equal(reference[k], old["decoder." + k]) for k in reference)  # the original decoder
    assert_same_state(
        safetensors.torch.load_file(ref / "tokenizer" / "model.safetensors"),
        safetensors.torch.load_file(run / "tokenizer" / "model.safetensors"),
    )


def test_the_decoder_stage_validates_skating_and_distance(data_dir, base_model_dir, tmp_path):
    from maskcontrol.training.decoder_stage import DecoderStage

    folder = model_folder(base_model_dir, tmp_path / "m", "control")
    stage = DecoderStage(data_dir, folder, generated=4)
    metrics = stage.validate()
    assert set(metrics) == {"val_foot_skating", "val_distance_to_original_cm"}
    assert 0 <= metrics["val_foot_skating"] <= 1
    assert metrics["val_distance_to_original_cm"] == 0.0  # untrained: the original decoder itself
    batch = torch.utils.data.default_collate([stage.dataset[i] for i in range(2)])
    loss, logged = stage.training_step(stage.module, batch, torch.Generator())
    assert torch.isfinite(loss) and {"slip", "reference", "recon"} == set(logged)
    assert logged["reference"] == 0.0
    with pytest.raises(InputError, match="no tokenizer"):
        DecoderStage(data_dir, tmp_path)


def test_bad_decoder_stage_arguments_are_one_line_errors(data_dir, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli_main(cli_train(data_dir, empty, "--generated", "0", stage="decoder")) == 2
    assert "--generated must be at least 1" in capsys.readouterr().err
    assert cli_main(cli_train(data_dir, empty, stage="decoder")) == 2
    assert "train the tokenizer first" in capsys.readouterr().err


def test_the_sampled_motion_latent_is_exact_codes_with_the_expectations_gradient():
    """`motion_decode="sampled"`: every position's latent is one code vector (what generation decodes), drawn
    from the logits (a confident position gives its top code), and its gradient is the DES expectation's."""
    generator = torch.Generator().manual_seed(0)
    codebook = torch.randn(16, 8)
    logits = torch.randn(3, 5, 16)
    logits[0, 0, 7] = 50.0  # certain: the draw must be code 7
    weights = torch.randn(3, 5, 8)
    grads = {}
    for mode in ("expected", "sampled"):
        leaf = logits.clone().requires_grad_(True)
        latent = motion_latent(leaf, codebook, mode, generator=generator)  # (3, 5, 8)
        (latent * weights).sum().backward()
        grads[mode] = leaf.grad
        if mode == "expected":
            torch.testing.assert_close(latent, torch.softmax(logits, -1) @ codebook)
        else:
            distances = torch.cdist(latent.detach().reshape(-1, 8), codebook)  # (15, 16)
            assert distances.min(-1).values.max() < 1e-5  # each position is one of the codes
            torch.testing.assert_close(latent[0, 0].detach(), codebook[7])
    torch.testing.assert_close(grads["sampled"], grads["expected"])
    with pytest.raises(ValueError, match="motion_decode"):
        motion_latent(logits, codebook, "argmax")


def test_control_init_from_a_branch_without_velocity_channels_widens_it(
    data_dir, base_model_dir, tmp_path, capsys
):
    """`train control --velocity-channels --init-from` an older branch starts from that branch widened (the
    same function), saves the flag in the component's config and, at a negligible learning rate, keeps those
    weights; a learning rate of 0 is a one-line error before any data is read."""
    from maskcontrol.models.control_branch import ControlBranch, with_velocity_channels

    old = model_folder(base_model_dir, tmp_path / "old", "control")
    assert cli_main(cli_train(data_dir, old, "--steps", "2", stage="control")) == 0
    new = model_folder(base_model_dir, tmp_path / "new", "control")
    capsys.readouterr()
    assert cli_main(cli_train(data_dir, new, "--steps", "1", "--lr", "0", stage="control")) == 2
    assert "lr must be positive" in capsys.readouterr().err and not (new / "control").exists()
    extra = ["--velocity-channels", "--init-from", str(old / "control"), "--lr", "1e-12"]
    assert cli_main(cli_train(data_dir, new, "--steps", "1", *extra, stage="control")) == 0
    widened = with_velocity_channels(load_component(ControlBranch, old / "control")).state_dict()
    trained = load_component(ControlBranch, new / "control")
    assert trained.config.velocity_channels
    state = trained.state_dict()
    assert state.keys() == widened.keys()
    assert all(torch.allclose(state[k], widened[k], atol=1e-8) for k in state)
