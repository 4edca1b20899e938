import numpy as np
import pytest

from maskcontrol.data.dataset import MotionWindowDataset, TextMotionDataset, parse_text_line, read_split
from maskcontrol.errors import InputError
from maskcontrol.motion.feature_layout import FEATURE_DIM
from maskcontrol.motion.features import features_to_joints


def write_layout(root, clips: dict[str, tuple[np.ndarray, list[str]]], split_ids=None):
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    for name, (features, lines) in clips.items():
        np.save(root / "new_joint_vecs" / f"{name}.npy", features)
        (root / "texts" / f"{name}.txt").write_text("\n".join(lines) + "\n")
    ids = split_ids or list(clips)
    for split in ("train", "val", "test"):
        (root / f"{split}.txt").write_text("\n".join(ids) + "\n")
    stacked = np.concatenate([c[0] for c in clips.values()])
    np.save(root / "Mean.npy", stacked.mean(0))
    np.save(root / "Std.npy", stacked.std(0) + 1e-3)


@pytest.fixture()
def layout(tmp_path, real_features):
    long = real_features.astype(np.float32)  # 199 frames
    short = real_features[:30].astype(np.float32)  # too short: dropped
    clips = {
        "000001": (
            long,
            [
                "a person walks#a/DET person/NOUN walk/VERB#0.0#0.0",
                "someone walks forward#someone/PRON walk/VERB forward/ADV#0.0#0.0",
                "the person turns#the/DET person/NOUN turn/VERB#2.0#5.0",  # frames 40..100: kept
                "too short segment#too/ADV short/ADJ segment/NOUN#1.0#2.5",  # 30 frames: dropped
            ],
        ),
        "000002": (short, ["tiny clip#tiny/ADJ clip/NOUN#nan#nan"]),
    }
    write_layout(tmp_path, clips, split_ids=["000001", "000002", "missing_id"])
    return tmp_path


def test_reader_splits_segments_and_filters(layout, real_features):
    records = read_split(layout, "train")
    names = sorted(r.name for r in records)
    assert names == ["000001", "000001@2-5"]
    segment = next(r for r in records if r.name == "000001@2-5")
    assert np.array_equal(segment.features, real_features[40:100].astype(np.float32))
    assert [c.text for c in segment.captions] == ["the person turns"]
    whole = next(r for r in records if r.name == "000001")
    assert {c.text for c in whole.captions} == {"a person walks", "someone walks forward"}
    assert whole.captions[0].tokens == ("a/DET", "person/NOUN", "walk/VERB")


def test_items_crop_to_unit_multiples_and_normalise(layout, real_features):
    data = TextMotionDataset(layout, "train", with_joints=True, seed=3)
    lengths, captions = set(), set()
    for epoch in range(12):
        data.set_epoch(epoch)
        for i in range(len(data)):
            item = data[i]
            length = item["length"]
            assert length % 4 == 0 and 40 <= length <= 196
            assert item["features"].shape == (196, FEATURE_DIM)
            assert (item["features"][length:] == 0).all()
            lengths.add((data.records[i].name, length))
            captions.add(item["caption"])
            # The crop is a contiguous window of the raw motion, normalised with the dataset's stats.
            raw = data.normalizer.denormalize(item["features"][:length].numpy())
            source = data.records[i].features
            starts = [s for s in range(len(source) - length + 1) if np.allclose(source[s], raw[0], atol=1e-4)]
            assert starts and np.allclose(source[starts[0] : starts[0] + length], raw, atol=1e-4)
            assert np.allclose(item["joints"][:length], features_to_joints(raw).numpy(), atol=1e-4)
    # 199 frames -> 196 or (with probability 1/3) 192; the 60-frame segment -> 60 or 56.
    assert {crop_length for n, crop_length in lengths if n == "000001"} == {192, 196}
    assert {crop_length for n, crop_length in lengths if n != "000001"} == {56, 60}
    assert {"a person walks", "someone walks forward", "the person turns"} <= captions


def test_items_are_deterministic_per_seed_and_epoch(layout):
    a = TextMotionDataset(layout, "train", seed=1)
    b = TextMotionDataset(layout, "train", seed=1)
    b.set_epoch(0)
    assert all(a[i]["caption"] == b[i]["caption"] and a[i]["length"] == b[i]["length"] for i in range(len(a)))


def test_window_dataset_covers_every_window(layout):
    data = MotionWindowDataset(layout, "train", window=64)
    assert len(data) == 199 - 64 + 1
    assert data[0].shape == (64, FEATURE_DIM)
    assert np.allclose(data[5][0].numpy(), data.clips[0][5])


def test_missing_parts_are_named(tmp_path, layout):
    with pytest.raises(InputError, match="dataset folder not found"):
        read_split(tmp_path / "nope", "train")
    (layout / "val.txt").unlink()
    with pytest.raises(InputError, match="missing file val.txt"):
        read_split(layout, "val")
    import shutil

    shutil.rmtree(layout / "texts")
    with pytest.raises(InputError, match="missing folder texts/"):
        read_split(layout, "train")


def test_parse_text_line_handles_nan_and_missing_fields():
    caption, start, end = parse_text_line("a man jumps#a/DET man/NOUN jump/VERB#nan#nan")
    assert caption.text == "a man jumps" and start == 0.0 and end == 0.0
    assert parse_text_line("   ") is None
