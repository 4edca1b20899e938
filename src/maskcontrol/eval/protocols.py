"""What each benchmark protocol of the MaskControl paper measures: the `Protocol` registry and the densities.

A `Protocol` says which joints are controlled and how densely (shared/design/maskcontrol-reference.md §4.2),
which rows (`Variant`s: ablation switches) are generated, whether an HSI objective applies (ProgMoGen, §2 of
peers-and-protocols.md), where the samples come from, which metric groups are computed and which paper table
the result is printed as. Every protocol runs through the one loop, `loop.evaluate`.

Protocols (`PROTOCOLS`; joints by name from `skeleton`):
  t2m              text only, no control (Tab. 2 quality columns)
  pelvis           pelvis (GMD / OmniControl pelvis-only, Tab. 2 first section)
  left_foot, right_foot, head, left_wrist, right_wrist    that one joint
  random           one of the 6 standard joints per sample
  all              the 6 standard joints together, on the same frames
  cross            one of the 63 non-empty subsets of the 6 per generation batch (the authors draw one per
                   256-sample call; ours per `batch_size` call)
  all22            all 22 joints together (ours)
  tab5             Tab. 5 component analysis on the pelvis: No Control / w/o Logits Regularizer (logits
                   optimisation only) / w/o Logits Optimization (control branch only) / Full model
  upper_body_edit  Tab. 3: pelvis and both feet from GT on every frame, the upper body from the text
  upper_body_edit_lower9   the same with all 9 lower-body joints (pelvis, hips, knees, ankles, feet)
  hsi_head_height, hsi_barrier, hsi_square   Tab. 4 (objective presets of `objectives.hsi_preset`),
                   rows Unconstrained / MaskControl
Density (control protocols; `--density`): "1", "2", "5" frames, "25%" of the length, "all" frames, or "mixed"
(one of these five per sample, the authors' --density -1, which "-1" also names). Frames are drawn uniformly
without replacement inside the GT length; all controlled joints of a sample share them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk

__all__ = [
    "DENSITIES",
    "METRIC_GROUPS",
    "PROTOCOLS",
    "REAL_ROW",
    "SELECTIONS",
    "SOURCES",
    "TABLES",
    "Protocol",
    "Variant",
    "get_protocol",
    "validate_density",
]

DENSITIES = ("1", "2", "5", "25%", "all", "mixed")  # the named densities (--density); "-1" = mixed
SELECTIONS = ("none", "fixed", "one_of", "cross")
TABLES = ("tab2", "tab3", "tab4", "tab5")
METRIC_GROUPS = ("text", "control", "quality", "hsi", "multimodality")
SOURCES = ("dataset", "prompts")
REAL_ROW = "Real"  # the ground-truth row of a dataset source (its motions through the same metric code)
# Metrics that are 0 for the Real row by construction: its FID is against itself, its targets are its own.
REAL_BY_CONSTRUCTION = frozenset(
    {"fid", "avg_err", "traj_fail_50cm", "loc_fail_50cm", "traj_fail_20cm", "loc_fail_20cm"}
)


def unfinished_row_name(variant: str) -> str:
    """The row of a variant's motions before their rig solve (`evaluate(compare_finish=True)`)."""
    return f"{variant} (no rig solve)"


@dataclass(frozen=True)
class Variant:
    """One generated row of a table: the ablation switches of the generation."""

    name: str  # row label
    control: bool = True  # pass the protocol's joint control / HSI objective (False: text only)
    use_control_branch: bool = True  # the Logits Regularizer (control branch); False: logits optim. only
    schedule: str | None = None  # logits-optimisation schedule; None: the one given to `evaluate`


@dataclass(frozen=True)
class Protocol:
    """What to measure: controlled joints and density, the rows, an HSI task, the metrics and the table."""

    name: str
    title: str  # table caption
    table: str  # paper layout of the markdown table: tab2 | tab3 | tab4 | tab5
    selection: str = "none"  # none | fixed (all `joints` together) | one_of (one per sample) | cross
    joints: tuple[int, ...] = ()  # the joints the selection draws from
    density: str | None = None  # default density of control protocols (see DENSITIES); None without control
    variants: tuple[Variant, ...] = (Variant("MaskControl"),)
    hsi_task: str | None = None  # objectives.HSI_TASKS name: head_height | barrier | square
    source: str = "dataset"  # dataset: the split's GT clips | prompts: HSI prompts of `frames` frames
    frames: int = sk.MAX_FRAMES  # motion length of a prompt source
    num_prompts: int = 32  # samples of a prompt source (ProgMoGen num_samples_limit=32)
    repeats: int = 10  # default repeats (MaskControl: 10, hard-coded)
    metrics: tuple[str, ...] = ("text", "control", "quality")  # METRIC_GROUPS computed
    joint_label: str = "-"  # the "Joint" column of Tab. 2

    def __post_init__(self) -> None:
        if self.table not in TABLES:
            raise ValueError(f"table must be one of {TABLES}, got {self.table!r}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {SELECTIONS}, got {self.selection!r}")
        free = self.selection == "none"
        if free != (not self.joints) or free != (self.density is None):
            raise ValueError("a joint selection needs joints and a density; 'none' takes neither")
        if self.density is not None:
            validate_density(self.density)
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if not self.variants or len({v.name for v in self.variants}) != len(self.variants):
            raise ValueError("a protocol needs variants with distinct names")
        if REAL_ROW in {v.name for v in self.variants}:
            raise ValueError("'Real' is the ground-truth row; name the variants otherwise")
        unknown = set(self.metrics) - set(METRIC_GROUPS)
        if unknown:
            raise ValueError(f"unknown metric groups {sorted(unknown)}; expected {METRIC_GROUPS}")
        if self.repeats < 1 or self.num_prompts < 1 or not sk.MIN_FRAMES <= self.frames <= sk.MAX_FRAMES:
            raise ValueError("repeats and num_prompts must be >= 1 and frames within 40..196")
        if self.source == "prompts" and (self.hsi_task is None or self.selection != "none"):
            raise ValueError("a prompt source is for HSI tasks without joint control")

    @property
    def controlled(self) -> bool:
        return self.selection != "none"

    def with_density(self, density: str) -> Protocol:
        """The protocol at another density (control protocols only)."""
        if not self.controlled:
            raise InputError(f"--density applies to joint-control protocols; {self.name!r} controls no joint")
        return replace(self, density=validate_density(density))

    def to_dict(self) -> dict:
        out = asdict(self)
        out["joints"] = [sk.JOINT_NAMES[j] for j in self.joints]
        return out


def validate_density(density: str | int) -> str:
    """A density name: N frames (1, 2, 5, ...), "25%", "all" or "mixed" ("-1" = mixed, "100%" = all)."""
    text = str(density).strip().lower()
    if text in ("-1", "mixed"):
        return "mixed"
    if text in ("all", "100%"):
        return "all"
    if text.isdigit() and int(text) >= 1:
        return str(int(text))
    if text == "25%":
        return text
    raise InputError(f"unknown density {density!r}; expected one of {', '.join(DENSITIES)} or N frames")


def _control_protocol(
    name: str, title: str, selection: str, joints: Sequence[int], label: str, **kw
) -> Protocol:
    return Protocol(
        name,
        title,
        kw.pop("table", "tab2"),
        selection=selection,
        joints=tuple(joints),
        density=kw.pop("density", "mixed"),
        joint_label=label,
        **kw,
    )


def _hsi_protocol(
    name: str, title: str, task: str, metrics: tuple[str, ...], source: str = "dataset"
) -> Protocol:
    """A Tab. 4 HSI protocol: rows Unconstrained / MaskControl (the task's objective), one repeat."""
    rows = (Variant("Unconstrained", control=False), Variant("MaskControl"))
    return Protocol(
        name, title, "tab4", hsi_task=task, variants=rows, source=source, repeats=1, metrics=metrics
    )


def _build_registry() -> dict[str, Protocol]:
    protocols = [Protocol("t2m", "Text-to-motion, no control", "tab2")]
    protocols.append(
        _control_protocol(
            "pelvis",
            "Pelvis control (GMD / OmniControl pelvis-only protocol)",
            "fixed",
            (sk.PELVIS,),
            "Pelvis",
        )
    )
    for joint in (sk.LEFT_FOOT, sk.RIGHT_FOOT, sk.HEAD, sk.LEFT_WRIST, sk.RIGHT_WRIST):
        name = sk.JOINT_NAMES[joint]
        label = name.replace("_", " ").capitalize()
        protocols.append(_control_protocol(name, f"{label} control", "fixed", (joint,), label))
    standard = sk.STANDARD_CONTROL_JOINTS
    protocols += [
        _control_protocol(
            "random", "One random joint of the 6 per sample", "one_of", standard, "Random (1 of 6)"
        ),
        _control_protocol("all", "The 6 standard joints together", "fixed", standard, "All 6"),
        _control_protocol(
            "cross",
            "Cross combinations: one of the 63 subsets of the 6 per generation batch",
            "cross",
            standard,
            "Cross (63)",
        ),
        _control_protocol("all22", "All 22 joints together (ours)", "fixed", sk.ALL_JOINTS, "All 22"),
        _control_protocol(
            "tab5",
            "Component analysis on pelvis control (Tab. 5)",
            "fixed",
            (sk.PELVIS,),
            "Pelvis",
            table="tab5",
            variants=(
                Variant("No Control", control=False),
                Variant("w/o Logits Regularizer", use_control_branch=False),
                Variant("w/o Logits Optimization", schedule="none"),
                Variant("Full model"),
            ),
        ),
        _control_protocol(
            "upper_body_edit",
            "Upper-body editing: pelvis and feet from GT on all frames (Tab. 3)",
            "fixed",
            (sk.PELVIS, sk.LEFT_FOOT, sk.RIGHT_FOOT),
            "Pelvis, feet",
            table="tab3",
            density="all",
        ),
        _control_protocol(
            "upper_body_edit_lower9",
            "Upper-body editing: all 9 lower-body joints from GT on all frames",
            "fixed",
            sk.LOWER_BODY,
            "Lower body (9)",
            table="tab3",
            density="all",
        ),
    ]
    protocols += [
        _hsi_protocol(
            "hsi_head_height",
            "HSI-1 head height constraint (ProgMoGen; GT heights at 0, L//2, L-1)",
            "head_height",
            ("text", "quality", "hsi"),
        ),
        _hsi_protocol(
            "hsi_barrier",
            "HSI-2 avoiding an overhead barrier (ProgMoGen)",
            "barrier",
            ("quality", "hsi"),
            source="prompts",
        ),
        _hsi_protocol(
            "hsi_square",
            "HSI-3 walking inside a 2 m square (ProgMoGen)",
            "square",
            ("quality", "hsi"),
            source="prompts",
        ),
    ]
    return {p.name: p for p in protocols}


PROTOCOLS: dict[str, Protocol] = _build_registry()


def get_protocol(protocol: str | Protocol) -> Protocol:
    """A `PROTOCOLS` entry by name (any case, "-" for "_"), or the given `Protocol` itself."""
    if isinstance(protocol, Protocol):
        return protocol
    key = str(protocol).strip().lower().replace("-", "_")
    if key not in PROTOCOLS:
        raise InputError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[key]
