"""The resumable training loop and the training script."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch.testing import assert_close

import torchreps
from torchreps.envs import make
from torchreps.training import load_checkpoint, save_checkpoint, train

ROOT = Path(__file__).resolve().parents[1]


def test_resume_continues_where_the_run_stopped(tmp_path):
    task = make("linear-quadratic")
    ckpt = tmp_path / "ckpt.pt"
    logged = []
    uninterrupted = torchreps.ContextualREPS(2, 3)
    train(uninterrupted, task, 6, 20, seed=1)
    interrupted = torchreps.ContextualREPS(2, 3)
    train(interrupted, task, 4, 20, seed=1, checkpoint_path=ckpt)
    assert load_checkpoint(ckpt)["iteration"] == 4
    resumed = torchreps.ContextualREPS(2, 3)
    history = train(
        resumed,
        task,
        6,
        20,
        seed=1,
        checkpoint_path=ckpt,
        log=lambda tag, v, step: logged.append((tag, step)),
    )
    assert len(history) == 2  # only the two missing updates ran
    assert_close(resumed.policy.a, uninterrupted.policy.a)
    assert ("charts/return", 100) in logged and ("reps/eta", 120) in logged


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"x": 1})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    try:
        save_checkpoint(path, {"x": 2})
    except OSError:
        pass
    assert load_checkpoint(path) == {"x": 1}  # the old checkpoint survives a failed write
    assert list(tmp_path.iterdir()) == [path]  # and no temporary file is left behind


@pytest.mark.parametrize(
    ("algo", "tags"),
    [
        ("creps", {"reps/kl", "reps/eta"}),
        ("cmaes", {"info/sigma", "policy/kl_to_previous"}),
        ("crkr", {"info/bandwidth", "policy/kl_to_previous"}),
        ("gpdirect", {"reps/kl", "info/model_return", "info/samples"}),
    ],
)
def test_train_script_writes_tensorboard_events(tmp_path, algo, tags):
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "train.py"),
        "--iterations",
        "3",
        "--samples",
        "10",
        "--algo",
        algo,
        "--run-dir",
        str(run_dir),
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    assert (run_dir / "checkpoint.pt").exists()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert {"charts/return", "policy/entropy"} | tags <= set(events.Tags()["scalars"])
    assert len(events.Scalars("charts/return")) == 3
    if algo == "gpdirect":  # 20 real episodes before the first update, then 10 per update
        assert events.Scalars("info/samples")[-1].value == 20 + 2 * 10
