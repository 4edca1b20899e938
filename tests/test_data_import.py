import numpy as np

from maskcontrol.apps.cli import main
from maskcontrol.data.dataset import TextMotionDataset
from maskcontrol.motion.bvh import write_bvh


def test_bvh_clips_import_into_a_readable_layout(tmp_path, real_joints):
    bvh = tmp_path / "bvh"
    bvh.mkdir()
    write_bvh(bvh / "walk.bvh", real_joints)
    write_bvh(bvh / "short.bvh", real_joints[:120])
    (tmp_path / "captions.tsv").write_text(
        "walk\ta person walks around\nwalk\tsomeone strolls\nshort\ta man walks forward\n"
    )
    out = tmp_path / "data"
    assert (
        main(
            [
                "data",
                "import",
                "--bvh",
                str(bvh),
                "--captions",
                str(tmp_path / "captions.tsv"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    data = TextMotionDataset(out, "train")
    assert len(data) == 2 and {"a person walks around", "someone strolls"} <= set(data.captions())
    features = np.load(out / "new_joint_vecs" / "walk.npy")
    assert features.shape == (len(real_joints) - 1, 263)


def test_import_errors_are_one_line(tmp_path, capsys):
    (tmp_path / "c.tsv").write_text("no tab here\n")
    (tmp_path / "bvh").mkdir()
    assert (
        main(
            [
                "data",
                "import",
                "--bvh",
                str(tmp_path / "bvh"),
                "--captions",
                str(tmp_path / "c.tsv"),
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "name<TAB>caption" in capsys.readouterr().err
