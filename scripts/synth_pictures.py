"""Pictures of synthesized clips for the README: top views and a few rendered frames (docs/images/)."""

from pathlib import Path

import imageio.v3 as iio
import numpy as np

from maskcontrol.data.synth.writer import synthesize_clip
from maskcontrol.motion.render import plot_top_view, render_animation

out = Path("docs/images")
out.mkdir(parents=True, exist_ok=True)
frames = []
for index in (1, 2, 5, 9):
    clip = synthesize_clip(0, index)
    caption = clip.captions[0].text if hasattr(clip.captions[0], "text") else str(clip.captions[0])
    plot_top_view(clip.joints, out / f"synth_{index}_top.png", title=caption[:70])
    video = Path("/tmp") / f"synth_{index}.mp4"
    render_animation(clip.joints, video, title=caption[:60], size=320)
    movie = iio.imread(video, index=None)
    frames.append(np.concatenate([movie[i] for i in np.linspace(0, len(movie) - 1, 4).astype(int)], axis=1))
iio.imwrite(out / "synth_frames.png", np.concatenate(frames, axis=0))
print("wrote", sorted(p.name for p in out.iterdir()))  # noqa: T201 (a script: this line is its report)
