"""Look at episodes: image strips or short animations through MuJoCo's offscreen renderer.

Works headless with ``MUJOCO_GL=egl`` (or ``osmesa``); set it before ``mujoco`` is imported::

    MUJOCO_GL=egl python -c "
    import torch; from torchreps.envs import make; from torchreps.envs.sim.render import render
    task = make('hockey'); s = task.sample_contexts(2); w = task.initial_params().expand(2, -1)
    render(task, s, w, 'hockey.png')"

Any :class:`~torchreps.envs.MujocoTask` can be rendered: it has a compiled ``model``,
``episode_qpos(contexts, params) -> n x T x nq`` and a ``camera = (lookat, distance, azimuth,
elevation)`` (the hockey, sequential hockey and tetherball tasks).
"""

from __future__ import annotations

import pathlib
from typing import Any

import mujoco
import numpy as np
import torch

from .base import MujocoTask

__all__ = ["render"]


def render(
    task: Any,
    contexts: torch.Tensor,
    params: torch.Tensor,
    path: str | pathlib.Path | None = None,
    n_frames: int = 8,
    width: int = 320,
    height: int = 240,
    fps: int = 20,
) -> np.ndarray:
    """Render episodes of ``task`` and optionally save them.

    Args:
        task: a :class:`~torchreps.envs.MujocoTask`.
        contexts, params: the episodes, as for the task's ``evaluate`` (sequential hockey:
            ``params`` `n x 3 x 14`).
        path: ``*.png`` saves an image strip (one row per episode, ``n_frames`` columns
            equally spaced in time); ``*.gif`` saves an animation (episodes side by side, every
            physics step subsampled to ``fps``); ``None`` saves nothing.
        n_frames: columns of the strip.
        width, height: size of one frame in pixels.
        fps: frame rate of the animation.

    Returns:
        Frames `n x F x height x width x 3` (uint8): F = ``n_frames`` for a strip or ``None``
        path, the animation's frame count for a GIF.
    """
    if not isinstance(task, MujocoTask):
        raise TypeError(f"task must be a MujocoTask to be rendered, got {type(task).__name__}")
    if n_frames < 1 or width < 16 or height < 16 or fps < 1:
        raise ValueError("n_frames, fps must be >= 1 and width, height >= 16")
    suffix = None if path is None else pathlib.Path(path).suffix.lower()
    if suffix not in (None, ".png", ".gif"):
        raise ValueError(f"path must end in .png or .gif, got {path!r}")
    model: mujoco.MjModel = task.model
    qpos = task.episode_qpos(contexts, params).detach().cpu().numpy()  # n x T x nq
    n, t = qpos.shape[:2]
    if suffix == ".gif":
        step = max(1, round(1.0 / (fps * model.opt.timestep)))
        idx = np.arange(0, t, step)
    else:
        idx = np.linspace(0, t - 1, n_frames).round().astype(int)
    frames = np.zeros((n, len(idx), height, width, 3), dtype=np.uint8)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    lookat, distance, azimuth, elevation = task.camera
    camera.lookat[:] = lookat
    camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
    with mujoco.Renderer(model, height, width) as renderer:
        for i in range(n):
            for j, k in enumerate(idx):  # one image per requested frame
                q = qpos[i, k]
                if not np.isfinite(q).all():  # not simulated (outside the joint limits)
                    continue
                data.qpos[:] = q
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera)
                frames[i, j] = renderer.render()
    if suffix is not None:
        _save(frames, pathlib.Path(path), fps)
    return frames


def _save(frames: np.ndarray, path: pathlib.Path, fps: int) -> None:
    from PIL import Image  # Pillow comes with matplotlib

    n, f, h, w, _ = frames.shape
    if path.suffix.lower() == ".png":
        strip = frames.transpose(0, 2, 1, 3, 4).reshape(n * h, f * w, 3)
        Image.fromarray(strip).save(path)
    else:
        side_by_side = frames.transpose(1, 2, 0, 3, 4).reshape(f, h, n * w, 3)
        images = [Image.fromarray(im) for im in side_by_side]
        images[0].save(path, save_all=True, append_images=images[1:], duration=1000 // fps, loop=0)
