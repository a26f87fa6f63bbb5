"""Episodes as pictures: an animated GIF of an episode's frames, and a strip of a few.

Frames come from :meth:`Scene.capture <mixip.simulators.scene.Scene.capture>` (pybullet's
tiny renderer, no display needed). The GIF is written with Pillow (installed with
matplotlib); :func:`write_strip` draws through :func:`mixip.plotting.plot_frames`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["write_gif", "write_strip"]


def _check(frames: Sequence[tuple[float, np.ndarray]], path: str | Path,
           overwrite: bool) -> Path:
    if not frames:
        raise ValueError("no frames to write: capture them with scene.capture(every) or "
                         "evaluate(..., frame_every=...)")
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"'{path}' exists; choose another name or pass overwrite=True")
    if not path.absolute().parent.is_dir():
        raise FileNotFoundError(f"the folder of '{path}' does not exist")
    return path


def write_gif(frames: Sequence[tuple[float, np.ndarray]], path: str | Path, *,
              speed: float = 1.0, overwrite: bool = False) -> Path:
    """Write ``frames`` as an animated GIF that plays at ``speed`` times real time.

    Parameters
    ----------
    frames : sequence of (float, ndarray)
        ``(t, image)`` pairs, times increasing, images ``(height, width, 3)`` uint8.
    path : str or Path
        The GIF to write (its folder must exist).
    speed : float
        Playback speed relative to the simulated time (> 0).
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path
        ``path``.
    """
    path = _check(frames, path, overwrite)
    if not (speed > 0 and np.isfinite(speed)):
        raise ValueError(f"speed must be a positive number, got {speed!r}")
    try:
        from PIL import Image
    except ImportError as exc:
        raise RuntimeError("writing a GIF needs Pillow: pip install 'mixip[plot]'") from exc
    times = np.array([t for t, _ in frames], dtype=float)
    gaps = np.diff(times) if len(times) > 1 else np.array([0.1])
    # a GIF frame lasts a whole number of centiseconds, at least 2 in most viewers
    durations = [max(20, int(round(1000 * g / speed / 10)) * 10)
                 for g in np.append(gaps, gaps[-1])]
    images = [Image.fromarray(np.asarray(image, dtype=np.uint8)) for _, image in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=durations, loop=0)
    return path


def write_strip(frames: Sequence[tuple[float, np.ndarray]], path: str | Path, *,
                count: int = 6, title: str | None = None, overwrite: bool = False) -> Path:
    """Write ``count`` of ``frames``, evenly spread in time, side by side as a PNG.

    Parameters
    ----------
    frames : sequence of (float, ndarray)
        ``(t, image)`` pairs.
    path : str or Path
        The PNG to write.
    count : int
        Frames shown (all of them when there are fewer).
    title : str, optional
        The figure's title.
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path
        ``path``.
    """
    from mixip.plotting import plot_frames
    from mixip.validation import check_int

    path = _check(frames, path, overwrite)
    count = check_int(count, "count", minimum=1)
    picks = np.unique(np.round(np.linspace(0, len(frames) - 1, min(count, len(frames))))
                      .astype(int))
    fig = plot_frames([frames[i] for i in picks], title=title)
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
